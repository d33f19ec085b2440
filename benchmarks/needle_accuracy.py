"""Needle centre and tangent errors on synthetic episodes, from ground-truth or predicted masks.

    python benchmarks/needle_accuracy.py [--episodes 20] [--size 960x540] [--seed 810000]
                                         [--masks true|predicted] [--checkpoint CKPT]

`--masks predicted` takes the needle from the first frame's mask as `segment` writes it
from the video (the shipped segmenter, or `--checkpoint`), as `label` does.

Seeds 800000-800059 were used to develop the method (tests use 800000-800009); the
default 810000 onwards were not. A needle reported as not seen counts as an infinite
error, so it shows in the percentiles rather than dropping out of them (percentiles are
nearest-rank, taken upwards, so that a miss is never averaged with a hit).
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.segment.needle import needle_errors, needle_pose
from surgvil_label.synth import SynthConfig, synthesize_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--size", default="960x540")
    parser.add_argument("--seed", type=int, default=810000)
    parser.add_argument("--masks", choices=("true", "predicted"), default="true")
    parser.add_argument("--checkpoint", type=Path, default=None, help="segmenter for --masks predicted (default: the shipped one)")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    rows, seconds = [], 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seed, args.seed + args.episodes):
            episode = Path(tmp) / str(seed)
            synthesize_episode(episode, SynthConfig(frames=1, width=width, height=height, seed=seed, needle=True))
            masks = episode / "masks"
            if args.masks == "predicted":
                from surgvil_label.segment.infer import segment_video

                masks = episode / "predicted"
                segment_video(episode / "video.mp4", masks, end=1, checkpoint=args.checkpoint)
            mask = cv2.imread(str(masks / "000000.png"), cv2.IMREAD_UNCHANGED)
            started = time.perf_counter()
            pose = needle_pose(mask)
            seconds += time.perf_counter() - started
            truth = json.loads((episode / "gt.json").read_text())["needle"]
            rows.append((*needle_errors(pose, truth), pose.ends_seen))
    errors = np.array(rows)
    source = "ground-truth masks" if args.masks == "true" else f"predicted masks ({args.checkpoint or 'shipped segmenter'})"
    print(f"needle from {source}, {width}x{height}, {args.episodes} episodes from seed {args.seed}, "
          f"{1000 * seconds / args.episodes:.0f} ms per mask")
    for label, chosen in (("all", errors[:, 2] >= 0), ("both ends seen", errors[:, 2] == 2),
                          ("one end seen", errors[:, 2] == 1)):
        if chosen.any():
            centre, tangent = errors[chosen, 0], errors[chosen, 1]
            print(f"  {label:15s} n={chosen.sum():3d}  centre px median {_rank(centre, 50):5.2f} "
                  f"p90 {_rank(centre, 90):6.2f}   tangent deg median {_rank(tangent, 50):5.2f} "
                  f"p90 {_rank(tangent, 90):6.2f}")
    print(f"  not seen: {(errors[:, 2] == 0).sum()}")


def _rank(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q, method="higher"))


if __name__ == "__main__":
    main()
