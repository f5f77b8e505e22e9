"""Synthetic PS2.0-like around-view scenes: slot layouts, rendering and the dataset writer."""

from labcl_ros.data.synth.generate import SynthSummary, generate_dataset
from labcl_ros.data.synth.render import Scene, render_scene

__all__ = ["Scene", "SynthSummary", "generate_dataset", "render_scene"]
