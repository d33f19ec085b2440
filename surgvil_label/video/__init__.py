"""Video decode/encode and the camera model."""

from surgvil_label.video.camera import Camera, undistorter
from surgvil_label.video.io import VideoInfo, VideoWriter, open_video_writer, probe_video, read_frame, read_frames

__all__ = ["Camera", "VideoInfo", "VideoWriter", "open_video_writer", "probe_video", "read_frame", "read_frames", "undistorter"]
