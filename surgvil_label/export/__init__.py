"""Datasets that stock loaders read: LeRobot v3.0 (`lerobot`) and GR00T's LeRobot v2.1 + modality.json (`gr00t`).

`FORMATS` and `CAMERA_MOTION` are importable anywhere; `export_dataset` and `ExportConfig`
load the writers (numpy, scipy, pyarrow, PyAV) on first use, so a light process (the API
validating a request) can import this package without the `ml` extra.
"""

FORMATS = ("lerobot", "gr00t")
# What becomes of episodes with camera motion or cuts: cut into still stretches, left out, kept whole.
CAMERA_MOTION = ("split", "drop", "keep")


def __getattr__(name):
    if name in ("export_dataset", "ExportConfig"):
        from surgvil_label.export import dataset

        return getattr(dataset, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CAMERA_MOTION", "FORMATS", "ExportConfig", "export_dataset"]
