import numpy as np
import pytest


@pytest.fixture
def past_line_across_shaft():
    """f(T_camera_shaft, K, shape, short_by=0.03) -> (H, W) pixels' distance (px) distal of the
    image line across the shaft `short_by` metres proximal of its origin (negative before it)."""

    def past(T: np.ndarray, K: np.ndarray, shape: tuple[int, int], short_by: float = 0.03) -> np.ndarray:
        start, end = (K @ (T[:3, 3] - s * T[:3, 2]) for s in (short_by, 0.0))
        start, end = start[:2] / start[2], end[:2] / end[2]
        distal = (end - start) / np.linalg.norm(end - start)
        ys, xs = np.mgrid[: shape[0], : shape[1]]
        return (xs - start[0]) * distal[0] + (ys - start[1]) * distal[1]

    return past


@pytest.fixture
def frame_errors():
    """f(instrument, camera, view, solution, config, gt) -> pose errors of one frame's solution against its gt.json frame."""
    from surgvil_label.pose.accuracy import pose_errors
    from surgvil_label.pose.quality import frame_fits

    def errors(instrument, camera, view, solution, config, gt) -> dict:
        frames = frame_fits(instrument, camera, [view], [view], solution, config)
        truth = {**gt, "frames": gt["frames"][view.index : view.index + 1]}
        return pose_errors({"instrument": instrument.name, "frames": [f.to_json() for f in frames]}, truth)

    return errors
