"""The closed-form shaft axis (pose/shaft.py) from ground-truth and from segmented masks.

    python benchmarks/shaft_axis.py [--episodes 2] [--frames 60] [--first-seed 700000] [--checkpoint CKPT]
                                    [--mask-edge 0,0.2]

Per mask source: the axis direction's angle to the true shaft axis and the origin's
distance to the true shaft origin (median, p90), its depth error (median, signed: negative
is nearer), and the share of frames whose direction is more than 5 deg off; the segmented
masks once per `--mask-edge` (`FitConfig.mask_edge_px`). Episodes are
those of `pose_accuracy.py` (held-out seeds 700000+, both instruments, 960x540); seeds
600000+ are the development ones.
"""

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.labels import TOOL_VALUES
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.shaft import shaft_axis_from_mask
from surgvil_label.segment.infer import segment_video
from surgvil_label.synth import SynthConfig, synthesize_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="per instrument")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--first-seed", type=int, default=700000)
    parser.add_argument("--checkpoint", type=Path, default=None, help="segmenter (default: the shipped one)")
    parser.add_argument("--mask-edge", default="0",
                        help="edge_px for the segmented masks (how far their edges sit outside the tool's, pixels); "
                             "several, comma-separated, give a row each")
    args = parser.parse_args()
    errors = {("masks", 0.0): []} | {("predicted", float(e)): [] for e in args.mask_edge.split(",")}
    with tempfile.TemporaryDirectory() as tmp:
        for instrument in ("lnd", "mcs"):
            for k in range(args.episodes):
                seed = args.first_seed + 100 * (instrument == "mcs") + k
                episode = synthesize_episode(Path(tmp) / f"{instrument}-{seed}",
                                             SynthConfig(instrument=instrument, frames=args.frames, seed=seed)).path
                segment_video(episode / "video.mp4", episode / "predicted", checkpoint=args.checkpoint)
                for (source, edge_px), rows in errors.items():
                    rows += axis_errors(episode, source, edge_px)
    print(f"shaft axis, {2 * args.episodes} episodes x {args.frames} frames from seed {args.first_seed}, 960x540")
    print(f"{'masks':16s} {'direction (deg)':>18s} {'origin (mm)':>14s} {'depth (mm)':>11s} {'> 5 deg':>8s}")
    for (source, edge_px), rows in errors.items():
        direction, origin, depth = np.array(rows).T
        name = "true" if source == "masks" else f"{source} {edge_px:+.2f}"
        print(f"{name:16s} {np.median(direction):8.2f} {np.percentile(direction, 90):9.2f}"
              f" {np.nanmedian(origin):6.2f} {np.nanpercentile(origin, 90):7.2f} {np.nanmedian(depth):+11.2f} {np.mean(direction > 5):8.1%}")


def axis_errors(episode: Path, masks: str, edge_px: float) -> list[tuple[float, float, float]]:
    """(direction deg, origin mm, depth mm) for each frame with an axis; a frame without one counts as 90 deg."""
    gt = json.loads((episode / "gt.json").read_text())
    K = load_camera(episode / "camera.json").K
    rows = []
    for frame in gt["frames"]:
        labels = cv2.imread(str(episode / masks / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE)
        axis = shaft_axis_from_mask(np.isin(labels, TOOL_VALUES), K, edge_px=edge_px)
        T = np.array(frame["T_camera_shaft"])
        if axis is None:
            rows.append((90.0, np.nan, np.nan))
            continue
        angle = np.degrees(np.arccos(np.clip(axis.direction @ T[:3, 2], -1.0, 1.0)))
        d = (axis.origin - T[:3, 3]) * 1000
        rows.append((angle, float(np.linalg.norm(d)), float(d[2])))
    return rows


if __name__ == "__main__":
    main()
