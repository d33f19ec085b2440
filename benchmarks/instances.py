"""Instance tracking of several instruments: identity switches per 1,000 frames.

    python benchmarks/instances.py [--episodes 3] [--frames 90] [--size 320x180] [--data synth|hand]
                                   [--masks true|predicted]

On `synth --tools 2` and `--tools 3` episodes (seeds 900000+) where the synthesizer has
them (SynthConfig.tools), else on hand-drawn clips of 2-3 crossing, pivoting shafts that
leave the view for up to 10 frames. Tracks the ground-truth tool masks (label 1), so the
figures are the tracker's alone (a shot opening with instruments touching tracked backwards as well,
as the instances stage does), or with `--masks predicted` (synth only) the shipped
segmenter's masks of the video, and prints per episode and overall:
identity switches (CLEAR-MOT style) and their rate per 1,000 frames, the share of true
instrument-frames matched at IoU >= 0.5, the mean IoU of matched instruments, the number
of tracks made per true instrument, and the tracker's frames/s.
"""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from surgvil_label.segment.instances import identity_switches, track_instances, track_opening_backwards


def synth_clip(folder: Path, tools: int, seed: int, frames: int, size, predicted: bool = False) -> tuple[list, list]:
    """(tool masks (H, W) bool, true instance ids (H, W) uint8) per frame of a synthetic episode."""
    from surgvil_label.synth import SynthConfig, synthesize_episode

    synthesize_episode(folder, SynthConfig(tools=tools, seed=seed, frames=frames, width=size[0], height=size[1]))
    masks = folder / "masks"
    if predicted:
        from surgvil_label.segment.infer import segment_video

        masks = folder / "predicted"
        segment_video(folder / "video.mp4", masks)
    labels = [cv2.imread(str(masks / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in range(frames)]
    truth = [cv2.imread(str(folder / "instances" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in range(frames)]
    return [l == 1 for l in labels], truth


def hand_clip(tools: int, seed: int, frames: int, size) -> tuple[list, list]:
    """Shafts through ports outside the view, swinging about them; each leaves the view once for 1-10 frames."""
    rng = np.random.default_rng(seed)
    w, h = size
    ports = [np.array([w / 2, h / 2]) + 0.8 * np.hypot(w, h) * np.array([np.cos(a), np.sin(a)])
             for a in rng.uniform(0, 2 * np.pi) + np.arange(tools) * 2 * np.pi / tools + rng.normal(0, 0.3, tools)]
    widths = rng.uniform(0.06, 0.1, tools) * h
    phases, periods = rng.uniform(0, 2 * np.pi, (2, tools)), rng.uniform(40, 90, (2, tools))
    gaps = [(s, s + rng.integers(1, 11)) for s in rng.integers(10, frames - 10, tools)]
    masks, truth = [], []
    for t in range(frames):
        ids = np.zeros((h, w), np.uint8)
        for k in range(tools):
            if gaps[k][0] <= t < gaps[k][1]:
                continue
            tip = np.array([w / 2, h / 2]) + 0.3 * np.array([w * np.sin(2 * np.pi * t / periods[0, k] + phases[0, k]),
                                                              h * np.sin(2 * np.pi * t / periods[1, k] + phases[1, k])])
            shaft = np.zeros((h, w), np.uint8)
            cv2.line(shaft, tuple(int(v) for v in tip), tuple(int(v) for v in ports[k]), 1, int(widths[k]))
            ids[shaft > 0] = k + 1  # later instruments in front
        masks.append(ids > 0)
        truth.append(ids)
    return masks, truth


def scores(pred: list, truth: list) -> dict:
    """Matched share, mean matched IoU and tracks per true instrument (one-to-one matching by IoU per frame)."""
    matched, ious, tracks_of = 0, [], {}
    total = sum(len(np.unique(g[g > 0])) for g in truth)
    for p, g in zip(pred, truth):
        p_ids, g_ids = np.unique(p[p > 0]), np.unique(g[g > 0])
        iou = np.array([[np.count_nonzero((g == a) & (p == b)) / np.count_nonzero((g == a) | (p == b)) for b in p_ids]
                        for a in g_ids]).reshape(len(g_ids), len(p_ids))
        for i, j in zip(*linear_sum_assignment(-iou)):
            if iou[i, j] >= 0.5:
                matched += 1
                ious.append(iou[i, j])
                tracks_of.setdefault(int(g_ids[i]), set()).add(int(p_ids[j]))
    return {"matched": matched / max(total, 1), "iou": float(np.mean(ious)) if ious else 0.0,
            "tracks_per_instrument": float(np.mean([len(v) for v in tracks_of.values()])) if tracks_of else 0.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3, help="per number of tools")
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--size", default="320x180")
    parser.add_argument("--data", choices=("synth", "hand"), default=None, help="default: synth where available")
    parser.add_argument("--masks", choices=("true", "predicted"), default="true")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    from surgvil_label.synth import SynthConfig

    data = args.data or ("synth" if "tools" in {f.name for f in dataclasses.fields(SynthConfig)} else "hand")
    print(f"data: {data} clips, {args.episodes} per tool count, {args.frames} frames at {args.size}; "
          f"tracking the {args.masks} tool masks")
    for tools in (2, 3):
        switches = frames = 0
        rows = []
        for e in range(args.episodes):
            seed = 900000 + 100 * tools + e
            with tempfile.TemporaryDirectory() as tmp:
                masks, truth = (synth_clip(Path(tmp) / "ep", tools, seed, args.frames, size, args.masks == "predicted")
                                if data == "synth"
                                else hand_clip(tools, seed, args.frames, size))
            started = time.perf_counter()
            pred = list(track_instances(masks))
            track_opening_backwards(masks.__getitem__, pred.__getitem__, pred.__setitem__, 0, len(pred),
                                    next_id=int(max(p.max() for p in pred)) + 1)
            fps = len(pred) / (time.perf_counter() - started)
            n = identity_switches(pred, truth)
            switches, frames = switches + n, frames + len(pred)
            rows.append(scores(pred, truth))
            r = rows[-1]
            print(f"  tools={tools} seed={seed}: {n} switches, matched {r['matched']:.3f}, IoU {r['iou']:.3f}, "
                  f"{r['tracks_per_instrument']:.2f} tracks/instrument, {fps:.0f} frames/s")
        mean = {k: np.mean([r[k] for r in rows]) for k in rows[0]}
        print(f"tools={tools}: {switches} identity switches in {frames} frames = "
              f"{1000 * switches / frames:.1f} per 1,000 frames; matched {mean['matched']:.3f}, IoU {mean['iou']:.3f}, "
              f"{mean['tracks_per_instrument']:.2f} tracks/instrument")


if __name__ == "__main__":
    main()
