import json

import numpy as np
import pytest

from surgvil_label.video import Camera, open_video_writer, probe_video, read_frames


def test_camera_json_round_trip_and_projection(tmp_path):
    camera = Camera(640, 480, 500.0, 510.0, 320.5, 240.25, (0.1, 0.0, 0.0, 0.0, 0.0))
    camera.save(tmp_path / "camera.json")
    assert json.loads((tmp_path / "camera.json").read_text()) == {
        "width": 640, "height": 480, "fx": 500.0, "fy": 510.0, "cx": 320.5, "cy": 240.25,
        "dist": [0.1, 0.0, 0.0, 0.0, 0.0],
    }
    assert Camera.load(tmp_path / "camera.json") == camera
    uv = camera.project(np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0]]))
    np.testing.assert_allclose(uv, [[320.5, 240.25], [345.5, 189.25]])


def test_camera_from_fov_is_centred():
    camera = Camera.from_fov(960, 540, 60.0)
    assert camera.fx == pytest.approx(480 / np.tan(np.radians(30)))
    assert (camera.cx, camera.cy) == (479.5, 269.5)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"width": 0}, "camera size must be positive"),
        ({"fx": -1.0}, "focal lengths must be positive"),
        ({"dist": (0.1,)}, r"dist must be \[k1, k2, p1, p2, k3\]"),
    ],
)
def test_bad_camera_is_refused(fields, message):
    values = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0, **fields}
    with pytest.raises(ValueError, match=message):
        Camera(**values)
    with pytest.raises(ValueError, match="missing cx, cy"):
        Camera.from_dict({"width": 64, "height": 48, "fx": 50.0, "fy": 50.0})


def test_video_round_trip(tmp_path):
    frames = [np.full((64, 96, 3), (10 * i, 128, 255 - 10 * i), np.uint8) for i in range(12)]
    with open_video_writer(tmp_path / "v.mp4", 96, 64, 25.0) as writer:
        for frame in frames:
            writer.write(frame)
    info = probe_video(tmp_path / "v.mp4")
    assert (info.frames, info.fps, info.width, info.height, info.codec) == (12, 25.0, 96, 64, "h264")
    decoded = list(read_frames(tmp_path / "v.mp4"))
    assert len(decoded) == 12
    assert max(np.abs(d.astype(int) - f).mean() for d, f in zip(decoded, frames)) < 3
    assert len(list(read_frames(tmp_path / "v.mp4", start=3, end=7))) == 4


def test_failed_write_leaves_no_file(tmp_path):
    with pytest.raises(RuntimeError):
        with open_video_writer(tmp_path / "v.mp4", 96, 64, 25.0) as writer:
            writer.write(np.zeros((64, 96, 3), np.uint8))
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_odd_size_and_non_video_are_refused(tmp_path):
    with pytest.raises(ValueError, match="even frame size"):
        with open_video_writer(tmp_path / "v.mp4", 95, 64, 25.0):
            pass
    (tmp_path / "notes.mp4").write_text("not a video")
    with pytest.raises(ValueError, match="notes.mp4: not a readable video"):
        probe_video(tmp_path / "notes.mp4")
