"""Frozen frames (public name): :class:`dvr_mi.render.frozen.FrozenRenderer`."""
from .render.frozen import FrozenRenderer, frame_inputs

__all__ = ["FrozenRenderer", "frame_inputs"]
