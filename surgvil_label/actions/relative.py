"""The paper's relative action: the motion from each frame's tool pose to the next.

action_t = [dp(3), dq(4), jaw] with
  dp  = p_{t+1} - p_t                 (m, in the camera frame)
  dq  = q_t^-1 * q_{t+1}              (the next tool frame's rotation relative to the current
                                       one, i.e. in the current tool frame: R_{t+1} = R_t dR)
  jaw = jaw_{t+1}                     (rad, the next absolute opening)
The last frame has no next one; it gets the action that holds still (dp 0, dq identity,
its own jaw), so every frame has an action and composing all N of them stays put at the end.
"""

from __future__ import annotations

import numpy as np

from surgvil_label.actions.track import PoseTrack, continuous, rotation, to_wxyz, to_xyzw

ACTION_NAMES = ("dx", "dy", "dz", "dqx", "dqy", "dqz", "dqw", "jaw")  # the exported order (dq as x, y, z, w)


def relative_actions(track: PoseTrack) -> np.ndarray:
    """(N, 8) float64 `[dx, dy, dz, dqx, dqy, dqz, dqw, jaw]` (ACTION_NAMES), dq with w >= 0."""
    position = np.concatenate([track.position, track.position[-1:]])
    quat = np.concatenate([track.quat_wxyz, track.quat_wxyz[-1:]])
    jaw = np.concatenate([track.jaw, track.jaw[-1:]])
    dp = position[1:] - position[:-1]
    dq = to_wxyz((rotation(quat[:-1]).inv() * rotation(quat[1:])).as_quat(canonical=True))
    return np.concatenate([dp, to_xyzw(dq), jaw[1:, None]], axis=1)


def compose_actions(position0: np.ndarray, quat0_wxyz: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The poses reached by applying `actions` (K, 8) from a start pose: position (K+1, 3), quat_wxyz (K+1, 4).

    The inverse of `relative_actions`: from the first pose of a track, its actions give back
    the track (quaternions hemisphere-continuous, as in `PoseTrack`).
    """
    actions = np.asarray(actions, dtype=np.float64)
    position = np.concatenate([[position0], position0 + np.cumsum(actions[:, :3], axis=0)])
    R = rotation(np.asarray(quat0_wxyz, dtype=np.float64))
    quats = [to_wxyz(R.as_quat())]
    for dq in to_wxyz(actions[:, 3:7]):
        R = R * rotation(dq)
        quats.append(to_wxyz(R.as_quat()))
    return position, continuous(np.array(quats))
