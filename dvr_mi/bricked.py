"""Sort-last rendering on Dask (public name): :class:`dvr_mi.distributed.bricked.BrickedRenderer`
and :func:`dvr_mi.distributed.bricked.render_bricked`."""
from .distributed.bricked import BrickedRenderer, BrickingWarning, render_bricked

__all__ = ["BrickedRenderer", "BrickingWarning", "render_bricked"]
