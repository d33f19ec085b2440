"""Instrument and needle segmentation: a MobileNetV2 U-Net, its training and video inference.

Importing this package loads no torch: the names below resolve on first use, so a light
process (the API) can import `surgvil_label.segment.needle` without it.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "SegmenterConfig": "model", "Segmenter": "model", "load_segmenter": "model", "save_segmenter": "model",
    "TrainConfig": "train", "train_segmenter": "train",
    "segment_video": "infer", "segment_frames": "infer", "predict_labels": "infer", "SegmentResult": "infer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
