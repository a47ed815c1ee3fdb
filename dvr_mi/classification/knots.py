"""Piecewise-linear functions evaluated in a kernel, in arithmetic (no table, no gather): the
transfer function of a ``tfmedium`` with few control points, and the gradient-opacity factor of
``dvr``'s shading.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from ..core.constants import KernelConstants


def inverse_widths(xs):
    """1 / (x_{i+1} - x_i) per segment of sorted knots xs (host floats), None for a segment of
    zero width (a step: the value right of it holds from there on).

    Worked numbers: xs = [0, 0.5, 0.5, 2] gives [2.0, None, 0.666...]."""
    w = np.diff(np.asarray(xs, np.float64))
    return [float(1.0 / v) if v > 0 else None for v in w]


def piecewise_linear(x, xs, ys, inv_widths):
    """y(x) through the knots (xs[i], ys[i]), clamped beyond the first and last, where ys[i] is
    a list of channel values and ``inv_widths`` is :func:`inverse_widths` of xs. In each segment
    the value is the lerp of the segment's two ends, so a segment with both ends 0 gives exactly
    0 (the extinction of an empty range stays exactly 0). Knots and values may be Python floats
    (baked into the kernel) or kernel-read ``mi.Float`` (a new function of the same knot count
    reuses the kernel). Returns the list of channels.

    Worked numbers: xs = [0, 1], ys = [[0], [4]]: x = -1, 0.25, 3 give 0, 1, 4."""
    y = [mi.Float(v) for v in ys[0]]
    for i, iw in enumerate(inv_widths):
        if iw is None:
            continue
        t = dr.clip((x - xs[i]) * iw, 0.0, 1.0)
        inside = x >= xs[i]
        y = [dr.select(inside, dr.lerp(a, b, t), c) for a, b, c in zip(ys[i], ys[i + 1], y)]
    return y


class KnotFunction:
    """A piecewise-linear function of C channels with its knots read from memory: knots at the
    host floats ``xs`` (their count and which segments have zero width fixed per instance),
    values ``values`` a flat Dr.Jit array of K x C entries (the control points; read when the
    function is made: a new transfer function makes a new one)."""

    def __init__(self, xs, values, channels):
        xs = np.asarray(xs, np.float64)
        iw = inverse_widths(xs)
        # only which segments are steps is kept on the host (it shapes the kernel); the knots
        # and their inverse widths are read from memory
        c = KernelConstants([*xs, *[0.0 if w is None else w for w in iw]])
        self.xs = [c[i] for i in range(len(xs))]
        self.iw = [None if w is None else c[len(xs) + i] for i, w in enumerate(iw)]
        # gathered here, before any kernel: inputs of a frozen frame (see KernelConstants)
        self.ys = [[dr.gather(mi.Float, values, mi.UInt32(channels * i + j)) for j in range(channels)]
                   for i in range(len(xs))]

    def __call__(self, x):
        return piecewise_linear(x, self.xs, self.ys, self.iw)
