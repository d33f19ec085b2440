"""Playing an episode faster: the paper resamples video episodes with a speed factor of 1.2.

Output frame k sits at time k / fps on the same grid as the input and shows source time
s_k = speed * k / fps: positions and the jaw are interpolated linearly, rotations by SLERP,
and the video frame shown is the nearest source frame (ties to the even one). Confidence is the lower of the two
source frames an output pose is interpolated between: an interpolated pose is only as
trustworthy as the weaker of its ends.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Slerp

from surgvil_label.actions.track import PoseTrack, continuous, rotation, to_wxyz

DEFAULT_SPEED = 1.2


def resample(track: PoseTrack, speed: float = DEFAULT_SPEED) -> PoseTrack:
    """The track played `speed` times faster, at the same fps: floor((N-1)/speed) + 1 frames.

    speed 1.0 returns the same poses; `source_index` of the result names, for each output
    frame, the nearest frame of the episode (what the exported video shows there).
    """
    if not speed > 0:
        raise ValueError(f"speed factor must be > 0, got {speed}")
    n = len(track)
    count = int(np.floor((n - 1) / speed + 1e-9)) + 1
    s = np.minimum(np.arange(count) * speed, n - 1)  # source time in frames
    lo = np.floor(s).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    frac = (s - lo)[:, None]
    quat = track.quat_wxyz[lo]
    if n > 1:  # poses that land on a source frame keep its quaternion exactly, sign included
        between = to_wxyz(Slerp(np.arange(n), rotation(track.quat_wxyz))(s).as_quat())
        quat = np.where(frac == 0, quat, between)
    nearest = np.rint(s).astype(int)
    return PoseTrack(
        fps=track.fps,
        position=track.position[lo] + frac * (track.position[hi] - track.position[lo]),
        quat_wxyz=continuous(quat),
        jaw=track.jaw[lo] + frac[:, 0] * (track.jaw[hi] - track.jaw[lo]),
        confidence=np.where(frac[:, 0] == 0, track.confidence[lo], np.minimum(track.confidence[lo], track.confidence[hi])),
        source_index=track.source_index[nearest],
    )
