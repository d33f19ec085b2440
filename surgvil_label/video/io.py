"""Video files through PyAV (FFmpeg): H.264 writing, frame reading, probing."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from surgvil_label.files import atomic_path


@dataclass(frozen=True)
class VideoInfo:
    frames: int
    fps: float
    width: int
    height: int
    codec: str


class VideoWriter:
    """Encodes RGB uint8 frames (H, W, 3) into an open H.264 stream; see `open_video_writer`."""

    def __init__(self, container, stream):
        self._container, self._stream = container, stream
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames  # in units of the stream's 1/fps time base
        self._container.mux(self._stream.encode(frame))
        self.frames += 1

    def _flush(self) -> None:
        self._container.mux(self._stream.encode(None))


@contextlib.contextmanager
def open_video_writer(path: str | Path, width: int, height: int, fps: float, crf: int = 20) -> Iterator[VideoWriter]:
    """An H.264 (yuv420p) mp4 writer; the file appears at `path` only if the block succeeds.

    Identical frames give identical bytes: x264's macroblock-tree rate control is off
    because its floating-point state was seen to vary from run to run in a process that
    also renders with Mesa, changing the output.
    """
    if width % 2 or height % 2:
        raise ValueError(f"H.264 yuv420p needs an even frame size, got {width}x{height}")
    with atomic_path(path) as tmp:
        container = av.open(str(tmp), mode="w", format="mp4")
        try:
            stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
            stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
            stream.options = {"crf": str(crf), "preset": "veryfast", "threads": "2", "x264-params": "mbtree=0"}
            writer = VideoWriter(container, stream)
            yield writer
            writer._flush()
        finally:
            container.close()


def read_frames(path: str | Path, start: int = 0, end: int | None = None) -> Iterator[np.ndarray]:
    """Yields RGB uint8 frames (H, W, 3) with index in [start, end)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for i, frame in enumerate(container.decode(stream)):
            if end is not None and i >= end:
                break
            if i >= start:
                yield frame.to_ndarray(format="rgb24")


def read_frame(path: str | Path, index: int) -> np.ndarray:
    """The RGB uint8 frame (H, W, 3) with this index, found by seeking to the keyframe before it."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        rate, base, first = stream.average_rate or stream.guessed_rate, stream.time_base, stream.start_time or 0
        if rate and base and index > 0:
            container.seek(first + int(index / rate / base), stream=stream, backward=True)
        for frame in container.decode(stream):
            at = round(float((frame.pts - first) * base * rate)) if frame.pts is not None and rate else None
            if at is None:
                break  # no timestamps to go by: count frames from the start instead
            if at >= index:
                return frame.to_ndarray(format="rgb24")
    for frame in read_frames(path, index, index + 1):
        return frame
    raise ValueError(f"{Path(path).name}: no frame {index}")


def probe_video(path: str | Path) -> VideoInfo:
    """Counts frames by decoding (container headers can lie) and reads size, fps, codec.

    Decoding a long video takes a while and every stage of an episode checks its video, so
    the answer is kept per file: its inode, modification time and size, which survive a
    rename (an upload is probed, then moved to its content address).
    """
    path = Path(path)
    try:
        stat = path.stat()
    except OSError as e:
        raise ValueError(f"{path.name}: not a readable video ({e.strerror})") from None
    key = (stat.st_dev, stat.st_ino, stat.st_mtime_ns, stat.st_size)
    if key not in _probed:
        if len(_probed) >= 256:
            _probed.pop(next(iter(_probed)))
        _probed[key] = _probe(str(path.resolve()))
    return _probed[key]


_probed: dict[tuple, VideoInfo] = {}


def _probe(path: str) -> VideoInfo:
    try:
        container = av.open(path)
    except av.error.FFmpegError as e:
        raise ValueError(f"{Path(path).name}: not a readable video ({e})") from None
    with container:
        if not container.streams.video:
            raise ValueError(f"{Path(path).name}: no video stream; use an H.264/H.265/AV1/VP9 file")
        stream = container.streams.video[0]
        try:
            frames = sum(1 for _ in container.decode(stream))
        except av.error.FFmpegError as e:
            raise ValueError(f"{Path(path).name}: the video stream does not decode ({e})") from None
        if frames == 0:
            raise ValueError(f"{Path(path).name}: the video stream has no frames")
        fps = float(stream.average_rate or stream.guessed_rate or 0)
        return VideoInfo(frames, fps, stream.codec_context.width, stream.codec_context.height, stream.codec_context.name)
