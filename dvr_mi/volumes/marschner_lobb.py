"""The Marschner-Lobb test signal (Marschner & Lobb, Visualization '94), exact and on grids.

On [-1, 1]^3 with f_M = 6 and alpha = 0.25::

    rho(x, y, z) = (1 - sin(pi z / 2) + alpha (1 + cos(2 pi f_M cos(pi r / 2)))) / (2 (1 + alpha))

with r = sqrt(x^2 + y^2). Values lie in [0, 1]; the classic view is the 0.5 level.
"""
from __future__ import annotations

import numpy as np

F_M = 6.0
ALPHA = 0.25


def marschner_lobb(x, y, z):
    """The exact signal (numpy, any shape).

    >>> float(marschner_lobb(0.0, 0.0, 0.0))
    0.6
    """
    r = np.sqrt(np.square(x) + np.square(y))
    rho_r = np.cos(2 * np.pi * F_M * np.cos(np.pi * r / 2))
    return (1 - np.sin(np.pi * np.asarray(z) / 2) + ALPHA * (1 + rho_r)) / (2 * (1 + ALPHA))


def marschner_lobb_gradient(x, y, z):
    """Exact gradient (d/dx, d/dy, d/dz) of :func:`marschner_lobb`, stacked on the last axis."""
    x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, z)))
    r = np.sqrt(x * x + y * y)
    k = 1 / (2 * (1 + ALPHA))
    # d rho_r / dr = -sin(2 pi fM cos(pi r/2)) * 2 pi fM * (-sin(pi r / 2) pi / 2)
    drho_dr = np.sin(2 * np.pi * F_M * np.cos(np.pi * r / 2)) * 2 * np.pi * F_M * np.sin(np.pi * r / 2) * np.pi / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        dx = np.where(r > 0, k * ALPHA * drho_dr * x / r, 0.0)
        dy = np.where(r > 0, k * ALPHA * drho_dr * y / r, 0.0)
    dz = -k * np.cos(np.pi * z / 2) * np.pi / 2
    return np.stack([dx, dy, dz], axis=-1)


def cell_centres(n: int) -> np.ndarray:
    """Cell-centre coordinates of an n-cell grid over [-1, 1] (Mitsuba's voxel convention)."""
    return -1.0 + (np.arange(n) + 0.5) * (2.0 / n)


def marschner_lobb_grid(n: int) -> np.ndarray:
    """The signal sampled at the cell centres of an n^3 grid over [-1, 1]^3, (Z, Y, X) float32.

    Built one z-slice at a time (in float64), so a 512^3 grid needs its 0.5 GiB and no more."""
    c = cell_centres(n)
    y, x = np.meshgrid(c, c, indexing="ij")
    out = np.empty((n, n, n), np.float32)
    for k, z in enumerate(c):
        out[k] = marschner_lobb(x, y, z)
    return out
