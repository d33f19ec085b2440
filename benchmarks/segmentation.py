"""Segmentation accuracy and speed on held-out synthetic episodes (seeds 800000+, never trained on).

    python benchmarks/segmentation.py [--episodes 4] [--frames 30] [--size 960x540] [--checkpoint CKPT] [--threads N]
                                      [--precision auto|float32|bfloat16] [--flip-average | --no-flip-average]
                                      [--poses] [--work-width W] [--needle-offset X] [--guide-radius R]
                                      [--first-seed S]

Prints tool and needle IoU per episode and over all frames (at the frame size), the
needle centre and tangent errors from the first predicted mask, frames/s of the network
alone at the working resolution and of the whole decode-resize-segment-upsample path,
and with `--poses` the pose errors of fits from predicted masks beside fits from the
ground-truth ones. `--work-width`, `--needle-offset` and `--guide-radius` try the
checkpoint at another resolution, needle offset or guided filter (0: none); choose them
on validation seeds (`--first-seed 200900`), not on these.
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from surgvil_label.segment.augment import pad_to_stride
from surgvil_label.segment.data import BENCHMARK_SEEDS, FrameSet, read_episode, to_working
from surgvil_label.segment.infer import PRECISIONS, for_inference, segment_frames, working_logits
from surgvil_label.segment.model import load_segmenter
from surgvil_label.segment.needle import needle_errors, needle_pose
from surgvil_label.segment.train import iou_per_class
from surgvil_label.synth import SynthConfig, synthesize_episode

CASES = (("lnd", False), ("lnd", True), ("mcs", False), ("mcs", True))


def predicted_masks(model, episodes: list[Path], batch_size: int) -> list[tuple[FrameSet, np.ndarray]]:
    """Per episode: its frames with true labels, and the predicted labels (N, H, W).

    The needle-pose errors (segment/needle.py on the first predicted mask against
    gt.json's "needle") are computed from these.
    """
    results = []
    for folder in episodes:
        frames = read_episode(folder)
        results.append((frames, np.stack(list(segment_frames(model, frames.images, batch_size)))))
    return results


def network_fps(model, frames: np.ndarray, batch_size: int, repeats: int = 3) -> float:
    """Frames/s of the network alone on working-size, padded batches (inference mode; both passes
    where the config averages each frame with its mirror)."""
    size = model.config.work_size(frames.shape[2], frames.shape[1])
    batch = np.stack([pad_to_stride(to_working(f, size)) for f in frames[:batch_size]])
    x = torch.from_numpy(batch).permute(0, 3, 1, 2).float()
    with torch.inference_mode():
        working_logits(model, x)
        started = time.perf_counter()
        for _ in range(repeats):
            working_logits(model, x)
    return repeats * len(batch) / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=4, help="held-out episodes, cycling instrument x needle")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", default="960x540")
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped segmenter")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--precision", choices=PRECISIONS, default="auto", help="what the network computes in")
    parser.add_argument("--poses", action="store_true", help="also fit every episode from predicted and true masks")
    parser.add_argument("--work-width", type=int, default=None, help="run the network at this width (default: the checkpoint's)")
    parser.add_argument("--needle-offset", type=float, default=None, help="the needle logit's offset (default: the checkpoint's)")
    parser.add_argument("--guide-radius", type=int, default=None, help="the guided filter's radius (default: the checkpoint's)")
    parser.add_argument("--flip-average", action=argparse.BooleanOptionalAction, default=None,
                        help="average each frame's logits with its mirror's (default: the checkpoint's)")
    parser.add_argument("--first-seed", type=int, default=BENCHMARK_SEEDS[0],
                        help=f"episodes' first seed (default {BENCHMARK_SEEDS[0]}, held out; validation seeds are 200000+)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.split("x"))
    model = for_inference(load_segmenter(args.checkpoint), args.precision)
    model.config = model.config.overridden(args.work_width, args.needle_offset, args.guide_radius,
                                           flip_average=args.flip_average)
    with tempfile.TemporaryDirectory() as tmp:
        folders, labels = [], []
        for k in range(args.episodes):
            instrument, needle = CASES[k % len(CASES)]
            config = SynthConfig(instrument=instrument, needle=needle, frames=args.frames, seed=args.first_seed + k,
                                 width=width, height=height)
            folders.append(synthesize_episode(Path(tmp) / f"ep{k}", config).path)
            labels.append(f"seed {config.seed} {instrument}{' + needle' if needle else ''}")
        started = time.perf_counter()
        results = predicted_masks(model, folders, args.batch_size)
        total_fps = sum(len(f) for f, _ in results) / (time.perf_counter() - started)
        needles = [_needle_line(folder, predicted[0]) for folder, (_, predicted) in zip(folders, results)]
        poses = ([_pose_errors(folder, predicted, model.config.tool_edge_px) for folder, (_, predicted) in zip(folders, results)]
                 if args.poses else [])
    work_w, work_h = model.config.work_size(width, height)
    print(f"segmentation, {args.episodes} held-out episodes x {args.frames} frames at {width}x{height}, "
          f"working size {work_w}x{work_h}, {torch.get_num_threads()} torch threads, {model.compute_dtype}")
    for label, (frames, predicted) in zip(labels, results):
        print(f"  {label:24s} {_iou_line(iou_per_class(predicted, frames.labels))}")
    for label, line in zip(labels, needles):
        if line:
            print(f"  {label:24s} needle from the first predicted mask: {line}")
    everything = iou_per_class(np.concatenate([p for _, p in results]), np.concatenate([f.labels for f, _ in results]))
    print(f"  {'all frames':24s} {_iou_line(everything)}")
    print(f"  network alone: {network_fps(model, results[0][0].images, args.batch_size):.1f} frames/s at {work_w}x{work_h}")
    print(f"  end to end (decode, resize, network, upsample, argmax): {total_fps:.1f} frames/s at {width}x{height}")
    if poses:
        print("pose errors, median over all frames: predicted masks / ground-truth masks")
        for key in poses[0][0]:
            unit, scale = ("mm", 1000.0) if key.endswith("_m") else ("deg", 1.0)
            pred, true = (np.median(np.concatenate([p[i][key] for p in poses])) * scale for i in (0, 1))
            print(f"  {key.rsplit('_', 1)[0]:10s} ({unit}) {pred:7.2f} / {true:7.2f}")


def _needle_line(folder: Path, first_labels: np.ndarray) -> str | None:
    truth = json.loads((folder / "gt.json").read_text())["needle"]
    if truth is None:
        return None
    pose = needle_pose(first_labels.astype(np.uint8))
    if pose.centre is None:
        return f"not found ({pose.reason})"
    centre, tangent = needle_errors(pose, truth)
    return f"centre {centre:.2f} px, tangent {tangent:.2f} deg"


def _pose_errors(folder: Path, predicted: np.ndarray, tool_edge_px: float) -> tuple[dict, dict]:
    """Pose errors of the fit from the predicted masks, with the note `segment` writes beside
    them (the segmenter's `tool_edge_px`), and of the fit from the true ones."""
    from surgvil_label.labels import write_segmenter_note
    from surgvil_label.pose.accuracy import pose_errors
    from surgvil_label.pose.episode import fit_video, load_camera

    masks = folder / "predicted-masks"
    masks.mkdir()
    for k, labels in enumerate(predicted):
        cv2.imwrite(str(masks / f"{k:06d}.png"), labels.astype(np.uint8))
    write_segmenter_note(masks, "benchmark", tool_edge_px)
    gt = json.loads((folder / "gt.json").read_text())
    camera = load_camera(folder / "camera.json")
    return tuple(pose_errors(fit_video(folder / "video.mp4", gt["instrument"], camera, m), gt) for m in (masks, folder / "masks"))


def _iou_line(iou: dict) -> str:
    return "  ".join(f"{k} IoU {'-' if v is None else f'{v:.3f}'}" for k, v in iou.items())


if __name__ == "__main__":
    main()
