"""Synthetic surgical episodes with exact ground truth (training, tests, demos, accuracy)."""

from surgvil_label.synth.episode import SynthConfig, SynthResult, synthesize_episode

__all__ = ["SynthConfig", "SynthResult", "synthesize_episode"]
