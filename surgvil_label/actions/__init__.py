"""Poses -> weak robot-action labels: states, relative actions, resampling, statistics."""

from surgvil_label.actions.relative import ACTION_NAMES, compose_actions, relative_actions
from surgvil_label.actions.resample import DEFAULT_SPEED, resample
from surgvil_label.actions.stats import statistics
from surgvil_label.actions.table import EpisodeActions, actions_table, episode_actions, write_actions
from surgvil_label.actions.track import STATE_NAMES, PoseTrack, load_track, to_wxyz, to_xyzw, track_from_poses

__all__ = ["ACTION_NAMES", "DEFAULT_SPEED", "STATE_NAMES", "EpisodeActions", "PoseTrack", "actions_table",
           "compose_actions", "episode_actions", "load_track", "relative_actions", "resample", "statistics",
           "to_wxyz", "to_xyzw", "track_from_poses", "write_actions"]
