"""Pose accuracy and speed of the fit on held-out synthetic episodes.

    python benchmarks/pose_accuracy.py [--episodes 2] [--frames 60] [--device cpu] [--instruments lnd,mcs]
                                       [--tools 1,2] [--masks true|predicted] [--checkpoint CKPT]
                                       [--precision auto|float32|bfloat16] [--first-seed 700000] [--set FIELD=VALUE ...]

Seeds 700000-700999 are held out: settings are chosen on development seeds 600000-600999
(`--first-seed 600000`) and calibrated on 900000-900999. With `--tools 2` (or 3) the other instruments cross
and occlude the primary one: the masks of every instrument go through the instances
stage, with the target given as a click on the primary instrument in the first frame,
as a user would, and the fit sees the target alone. The primary tool's motion does not
depend on the number of tools (its own random stream), so `--tools 1,2` compares the
same motions with and without company; `--instances true` takes the generator's own
instance masks instead (the fit's figure with a perfect tracker). `--masks predicted`
segments the video with the shipped segmenter first instead of taking the ground-truth masks
(the fit takes their edges back by the segmenter's `tool_edge_px` and keeps each frame's
tilt, from the masks' note, as `fit` does). `--set FIELD=VALUE` changes a FitConfig field
for the run (`--set mask_edge_px=0 --set follow_axis_tilt=true` fits the segmenter's masks
as drawn ones). Each episode's line gives its median signed depth error (negative: nearer
than the truth). With several tools the figures are also given over the frames in which
the others hide less than a tenth of the primary's wrist (`wrist_seen`): what company costs
where the wrist can be seen, apart from the roll and jaws no image shows.
"""

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from surgvil_label import pipeline
from surgvil_label.labels import OTHER_INSTRUMENT, TOOL
from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import fit_video, load_camera
from surgvil_label.pose.views import wrist_window
from surgvil_label.synth import SynthConfig, synthesize_episode

HELD_OUT_SEED = 700000
WRIST_SEEN = 0.9  # the share of the primary's wrist seen that counts a frame as one whose wrist shows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="per instrument")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--instruments", default="lnd,mcs", help="which of the two, e.g. mcs")
    parser.add_argument("--tools", default="1", help="instruments in view, e.g. 1 or 1,2")
    parser.add_argument("--masks", choices=("true", "predicted"), default="true")
    parser.add_argument("--checkpoint", type=Path, default=None, help="segmenter for --masks predicted (default: the shipped one)")
    parser.add_argument("--precision", default="auto", help="what the segmenter computes in: auto, float32 or bfloat16")
    parser.add_argument("--first-seed", type=int, default=HELD_OUT_SEED,
                        help="the needle driver's first seed; the scissors' is 100 on (600000: development)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a FitConfig field for this run, e.g. --set mask_edge_px=0.2 (repeatable)")
    parser.add_argument("--instances", choices=("tracked", "true"), default="tracked",
                        help="with several tools: the instances stage's split, or the generator's")
    args = parser.parse_args()
    if not set(args.instruments.split(",")) <= {"lnd", "mcs"}:
        parser.error(f"--instruments {args.instruments}: lnd, mcs or both")
    tables = {}
    for tools in (int(t) for t in args.tools.split(",")):
        tables[tools] = run(tools, args)
        report(tools, args, *tables[tools])
    if len(tables) > 1:
        base = min(tables)
        for tools in sorted(tables)[1:]:
            print(f"\nmedians with {tools} tools / with {base}: " + ratios(tables[tools][0], tables[base][0]))
            shown = np.concatenate(tables[tools][0]["wrist_seen"]) >= WRIST_SEEN
            if base == 1 and shown.any():  # the same motions, frame for frame
                print(f"  on the {shown.mean():.0%} of frames whose wrist the others leave seen: "
                      + ratios(tables[tools][0], tables[base][0], shown))


def ratios(errors: dict, base: dict, frames: np.ndarray | None = None) -> str:
    """The medians of `errors` over those of `base`, over the given frames (a boolean mask) or all."""
    def median(table, key):
        v = np.concatenate(table[key])
        return np.median(v if frames is None else v[frames])

    return ", ".join(f"{key.rsplit('_', 1)[0]} {median(errors, key) / median(base, key):.2f}x"
                     for key in ("origin_m", "rotation_deg", "tip_m", "jaw_deg"))


def run(tools: int, args) -> tuple[dict, float, int]:
    errors, seconds, frames = {}, 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for instrument in args.instruments.split(","):
            for k in range(args.episodes):
                seed = args.first_seed + 100 * (instrument == "mcs") + k
                episode = Path(tmp) / f"{instrument}-{seed}-{tools}"
                synthesize_episode(episode, SynthConfig(instrument=instrument, frames=args.frames, seed=seed, tools=tools))
                masks = episode / "masks"
                if args.masks == "predicted":
                    from surgvil_label.segment.infer import segment_video

                    masks = episode / "predicted"
                    segment_video(episode / "video.mp4", masks, checkpoint=args.checkpoint, device=args.device,
                                  precision=args.precision)
                if tools > 1:
                    masks = (true_target_masks(episode) if args.instances == "true"
                             else target_masks(episode, masks, instrument))
                started = time.perf_counter()
                poses = fit_video(episode / "video.mp4", instrument, load_camera(episode / "camera.json"), masks,
                                  config=fit_config(args))
                seconds += time.perf_counter() - started
                frames += len(poses["frames"])
                episode_errors = pose_errors(poses, json.loads((episode / "gt.json").read_text()))
                episode_errors["confident"] = np.array(["low_confidence" not in f["flags"] for f in poses["frames"]])
                if tools > 1:
                    episode_errors["wrist_seen"] = wrist_seen(episode, SynthConfig(instrument=instrument,
                                                                                   frames=args.frames, seed=seed))
                for key, values in episode_errors.items():
                    errors.setdefault(key, []).append(values)
                print(f"  {instrument} seed {seed}, {tools} tools: {len(poses['frames'])} frames fitted, median rotation "
                      f"{np.median(episode_errors['rotation_deg']):.2f} deg, depth bias {depth_bias_mm(poses, episode):+.2f} mm",
                      flush=True)
    return errors, seconds, frames


def wrist_seen(episode: Path, alone: SynthConfig) -> np.ndarray:
    """(N,) the share of the primary tool's pixels in its true wrist window that the others leave seen
    (0 where the window shows none of it even alone).

    The primary moves and is drawn the same with or without company (its own random streams),
    so the episode synthesized with it alone shows what the others hide part of.
    """
    folder = episode.with_name(episode.name + "-alone")
    synthesize_episode(folder, alone)
    truth, truth_alone = (json.loads((f / "gt.json").read_text())["frames"] for f in (episode, folder))
    K = load_camera(episode / "camera.json").K
    shares = []
    for frame, frame_alone in zip(truth, truth_alone):
        T = np.array(frame["T_camera_tool"])
        if not np.allclose(T, frame_alone["T_camera_tool"]):
            raise SystemExit(f"{episode.name}: the primary tool moves otherwise alone; wrist_seen cannot be measured")
        window, name = wrist_window(T[:3, 3], T[:3, 2], K), f"{frame['index']:06d}.png"
        seen = cv2.imread(str(episode / "instances" / name), cv2.IMREAD_GRAYSCALE) == 1
        whole = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE) == TOOL
        seen_px, whole_px = (window.sample(m.astype(np.float32), 64).sum() for m in (seen, whole))
        shares.append(seen_px / max(whole_px, 1e-6))
    return np.array(shares)


def fit_config(args) -> FitConfig:
    """FitConfig with the --set fields; mask_edge_px and follow_axis_tilt are otherwise left to the masks' note,
    as `fit` leaves them."""
    fields = {f.name: f.type for f in dataclasses.fields(FitConfig)}
    overrides = {}
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in fields:
            raise SystemExit(f"--set {item}: FitConfig has no field {name!r}")
        kind = fields[name].split(" | ")[0]
        if kind == "bool" and value.lower() not in ("true", "false"):
            raise SystemExit(f"--set {item}: {name} is true or false")
        overrides[name] = {"int": int, "str": str, "bool": lambda v: v.lower() == "true"}.get(kind, float)(value)
    return FitConfig(device=args.device, **overrides)


def depth_bias_mm(poses: dict, episode: Path) -> float:
    """Median signed depth error of the tool origin (negative: fitted nearer than it is)."""
    truth = json.loads((episode / "gt.json").read_text())["frames"]
    return 1000 * float(np.median([f["T_camera_tool"][2][3] - t["T_camera_tool"][2][3]
                                   for f, t in zip(poses["frames"], truth)]))


def target_masks(episode: Path, masks: Path, instrument: str) -> Path:
    """The instances stage on `masks`, the target clicked where the primary instrument is widest in frame 0."""
    primary = cv2.imread(str(episode / "instances" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    inside = cv2.distanceTransform(primary.astype(np.uint8), cv2.DIST_L2, 5)
    y, x = np.unravel_index(np.argmax(inside), inside.shape)
    folder = episode / "label"
    pipeline.create_episode(folder, episode / "video.mp4", instrument, "benchmark",
                            load_camera(episode / "camera.json"), target=f"{x},{y}")
    pipeline.import_masks(folder, masks)
    pipeline.run_instances(folder)
    return folder / "masks"


def true_target_masks(episode: Path) -> Path:
    """masks/ as the instances stage would write them with a perfect tracker: the primary tool 1, the others 3."""
    out = episode / "true-target"
    out.mkdir()
    for path in sorted((episode / "masks").glob("*.png")):
        labels = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        ids = cv2.imread(str(episode / "instances" / path.name), cv2.IMREAD_GRAYSCALE)
        labels = np.where(ids == 1, TOOL, np.where(ids > 1, OTHER_INSTRUMENT, labels)).astype(np.uint8)
        cv2.imwrite(str(out / path.name), labels)
    return out


def report(tools: int, args, errors: dict, seconds: float, frames: int) -> None:
    split = f", {args.instances} instances" if tools > 1 else ""
    print(f"\n{tools} tool(s), {args.masks} masks{split}: {frames} frames, 960x540, device {args.device}: "
          f"{frames / seconds:.2f} frames/s ({seconds / frames:.3f} s per frame, reading and fitting)")
    # The frames the fit vouches for (not flagged low_confidence): what a reviewer keeps.
    subsets = {"confident": np.concatenate(errors["confident"])}
    if "wrist_seen" in errors:
        subsets["wrist seen"] = np.concatenate(errors["wrist_seen"]) >= WRIST_SEEN
    titles = [f"{name} frames ({frames.mean():.0%}): median" for name, frames in subsets.items()]
    print(f"{'error':14s} {'median':>9s} {'p90':>9s}   " + "   ".join(titles))
    for key, values in errors.items():
        if key in ("confident", "wrist_seen"):
            continue
        v = np.concatenate(values)
        unit, scale = ("mm", 1000.0) if key.endswith("_m") else ("deg", 1.0)
        name = f"{key.rsplit('_', 1)[0]} ({unit})"
        medians = [f"{subset_median(v, frames, scale):>9s}".ljust(len(title))
                   for title, frames in zip(titles, subsets.values())]
        print(f"{name:14s} {np.median(v) * scale:9.2f} {np.percentile(v, 90) * scale:9.2f}   "
              + "   ".join(medians).rstrip())


def subset_median(values: np.ndarray, frames: np.ndarray, scale: float) -> str:
    """The median over the given frames; '-' for figures not per frame (jitter is per pair) or no frames."""
    if len(values) != len(frames) or not frames.any():
        return "-"
    return f"{np.median(values[frames]) * scale:.2f}"


if __name__ == "__main__":
    main()
