"""Segmenting a video: frames in batches at the working resolution, masks at the frame's size."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

from surgvil_label.files import staged_dir
from surgvil_label.labels import write_segmenter_note
from surgvil_label.segment.augment import pad_to_stride
from surgvil_label.segment.data import to_working
from surgvil_label.segment.edges import guided_filter
from surgvil_label.segment.model import SHIPPED, Segmenter, SegmenterConfig, load_segmenter

Progress = Callable[[int, int], None]
PRECISIONS = ("auto", "float32", "bfloat16")


@dataclass(frozen=True)
class SegmentResult:
    path: Path
    frames: int
    seconds: float


def for_inference(model: Segmenter, precision: str = "auto") -> Segmenter:
    """A copy with each batch norm folded into its convolution, weights channels-last.

    Same outputs (to float rounding), ~1.5x faster on CPU: the frames arrive as (N, H, W, 3)
    arrays, which are channels-last already, and the norms cost a fifth of the time.
    `precision` is what the convolutions compute in (`PRECISIONS`): "auto" takes bfloat16
    where the device has bfloat16 instructions (~2x faster again on such a CPU), else float32.
    """
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if isinstance(module, nn.Sequential) and len(module) > 1 and isinstance(module[0], nn.Conv2d) \
                and isinstance(module[1], nn.BatchNorm2d):
            module[0], module[1] = fuse_conv_bn_eval(module[0], module[1]), nn.Identity()
    fused.compute_dtype = compute_dtype(precision, next(fused.parameters()).device)
    return fused.to(memory_format=torch.channels_last)


def compute_dtype(precision: str, device: torch.device) -> torch.dtype:
    """The dtype `precision` (one of `PRECISIONS`) means on `device`."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return torch.bfloat16 if _native_bfloat16(device) else torch.float32
    return getattr(torch, precision)


def _native_bfloat16(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    # Without AVX512-BF16 or AMX, oneDNN emulates bfloat16 and is slower than float32.
    # torch exposes the CPU's features only under these private names.
    probes = (getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))
    return device.type == "cpu" and any(probe is not None and probe() for probe in probes)


def predict_labels(model: Segmenter, frames: list[np.ndarray]) -> np.ndarray:
    """Labels (N, H, W) uint8 in {0 background, 1 tool, 2 needle} for RGB uint8 frames (N, H, W, 3) of one size.

    The logits (`working_logits`), not the labels, are upsampled from the working size, so
    edges stay smooth and sub-working-pixel structures (the needle's wire) keep their width;
    with the config's `guide_radius`, the probabilities then follow the frame's own edges.
    """
    h, w = frames[0].shape[:2]
    work_w, work_h = model.config.work_size(w, h)
    device = next(model.parameters()).device
    batch = np.stack([pad_to_stride(to_working(f, (work_w, work_h))) for f in frames])
    with torch.inference_mode():
        x = torch.from_numpy(batch).to(device).permute(0, 3, 1, 2).float()
        logits = working_logits(model, x)[:, :, :work_h, :work_w]
        # Frame by frame from here: a batch at the frame's size outgrows the CPU's caches.
        return np.stack([_frame_labels(one[None], frame, model.config) for one, frame in zip(logits, frames)])


def working_logits(model: Segmenter, x: torch.Tensor) -> torch.Tensor:
    """Logits (N, 3, H, W) of padded working-size frames (N, 3, H, W), averaged with their mirror's
    where the config says `flip_average`. Call it under inference mode."""
    logits = model(x)
    if model.config.flip_average:
        logits = (logits + model(x.flip(-1)).flip(-1)) / 2
    return logits


def _frame_labels(logits: torch.Tensor, frame: np.ndarray, config: SegmenterConfig) -> np.ndarray:
    """Labels (H, W) of one frame (H, W, 3) from its working-size logits (1, 3, h, w)."""
    logits = F.interpolate(logits, size=frame.shape[:2], mode="bilinear", align_corners=False)
    if config.guide_radius:
        guide = torch.from_numpy(frame).to(logits.device).float().mean(dim=2)[None, None] / 255.0
        # The filter is linear and keeps sums, so the background is what the other two leave.
        foreground = guided_filter(guide, logits.softmax(dim=1)[:, 1:], config.guide_radius, config.guide_eps)
        # Its local linear fit can overshoot [0, 1] a little at strong edges.
        logits = torch.cat([1 - foreground.sum(dim=1, keepdim=True), foreground], dim=1).clamp_min(1e-6).log()
    return config.labels(logits)[0].cpu().numpy()


def segment_frames(model: Segmenter, frames: Iterable[np.ndarray], batch_size: int = 8) -> Iterator[np.ndarray]:
    """Labels (H, W) uint8 for each RGB frame (H, W, 3), in order, computed `batch_size` at a time."""
    batch = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == batch_size:
            yield from predict_labels(model, batch)
            batch = []
    if batch:
        yield from predict_labels(model, batch)


def segment_video(video: str | Path, out_dir: str | Path, start: int = 0, end: int | None = None, *,
                  checkpoint: str | Path | None = None, device: str = "cpu", batch_size: int = 8,
                  precision: str = "auto", progress: Progress | None = None, overwrite: bool = False) -> SegmentResult:
    """Writes `out_dir/NNNNNN.png` for video frames [start, end), numbered from `start`.

    The folder appears only when every mask is written, with its note (`labels.segmenter_note`):
    the checkpoint and how far its tool edges sit out. `checkpoint` defaults to the shipped
    segmenter; `end` to the video's end; `precision` is `for_inference`'s.
    """
    from surgvil_label.video import probe_video, read_frames

    started = time.perf_counter()
    info = probe_video(video)
    end = info.frames if end is None else end
    if not 0 <= start < end <= info.frames:
        raise ValueError(f"{Path(video).name}: frame range [{start}, {end}) is outside its {info.frames} frames; "
                         f"pass 0 <= --start < --end <= {info.frames}")
    if batch_size < 1:
        raise ValueError(f"batch size must be >= 1, got {batch_size}")
    model = for_inference(load_segmenter(checkpoint, device), precision)
    total = end - start
    with staged_dir(out_dir, overwrite) as stage:
        for i, labels in enumerate(segment_frames(model, read_frames(video, start, end), batch_size)):
            cv2.imwrite(str(stage / f"{i:06d}.png"), labels)
            if progress:
                progress(i + 1, total)
        written = len(list(stage.glob("*.png")))
        if written != total:
            raise ValueError(f"{Path(video).name}: decoded {written} of frames [{start}, {end}); the file may be truncated")
        write_segmenter_note(stage, Path(checkpoint or SHIPPED).name, model.config.tool_edge_px)
    return SegmentResult(Path(out_dir), total, time.perf_counter() - started)
