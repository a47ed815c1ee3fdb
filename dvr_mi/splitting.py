"""Analytic ray splitting: the emission-absorption integral over one trilinear cell, where the
data along the ray is a cubic, classified by a piecewise-linear transfer function.

The cell's stretch of the ray is cut where the cubic turns (:func:`dvr_mi.cells.turning_points`)
and where it crosses a control point of the transfer function (:func:`dvr_mi.cells.crossing`).
On each piece the transfer function is one linear segment, so the extinction is a cubic in t and
the optical depth is exact (:func:`dvr_mi.cells.linear_extinction_depth`); only the emission
c sigma T is left to quadrature: Gauss-Legendre with 4 nodes (exact for c sigma, a polynomial of
degree 6, where T is constant) on panels of optical depth at most ``panel_depth``, with T at each
node exact. Weiss and Westermann, "Analytic Ray Splitting for Controlled Precision DVR" (EuroVis
2021), split the same way.

The cubic is fitted through 4 samples of the data at u = 0, 1/3, 2/3, 1 of the stretch (the
trilinear field along a ray inside one cell is exactly a cubic, so 4 samples determine it; no
corner values are read).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .cells import crossing, cubic, linear_extinction_depth, turning_points
from .preintegration import GL_NODES, GL_WEIGHTS

#: Most control points a transfer function may have for ``split`` (each piece scans them all).
MAX_SPLIT_KNOTS = 32

#: Most quadrature panels on one piece.
MAX_PANELS = 64


def cubic_through(s0, s1, s2, s3):
    """(a0, a1, a2, a3): the cubic in u with values s0..s3 at u = 0, 1/3, 2/3, 1 (Newton's
    forward differences, in monomial form).

    Worked numbers: samples of u^3 (0, 1/27, 8/27, 1) give (0, 0, 0, 1)."""
    d1, d2, d3 = s1 - s0, s2 - 2.0 * s1 + s0, s3 - 3.0 * s2 + 3.0 * s1 - s0
    return (s0, 3.0 * d1 - 1.5 * d2 + d3, 4.5 * (d2 - d3), 4.5 * d3)


def behind(tau, C, tau_p, C_p):
    """(tau, C rgb) of what lies in front (tau, C) followed by a piece (tau_p, C_p): the piece's
    emission attenuated by the transmittance in front of it.

    Worked numbers: (ln 2, [0.5] * 3) then (ln 2, [0.5] * 3) gives (ln 4, [0.75] * 3)."""
    T = dr.exp(-tau)
    return tau + tau_p, [dr.fma(T, C_p[i], C[i]) for i in range(3)]


class KnotTable:
    """A transfer function's control points as the splitting reads them: knots xs (kernel
    constants, sorted), per knot the values (r, g, b, extinction x scale), per segment its slopes;
    built once per render from a ``tfmedium`` (before tracing)."""

    def __init__(self, knots):
        self.xs = knots.xs
        self.count = len(knots.xs)
        self.ys = knots.ys
        self.iw = knots.iw

    def segment_at(self, s):
        """(x0, values at x0, slopes) of the linear piece holding data value s (clamped beyond
        the ends: slope 0), each a list of 4 channels."""
        x0 = self.xs[0]
        v0 = list(self.ys[0])
        m = [mi.Float(0.0)] * 4
        for i, iw in enumerate(self.iw):
            if iw is None:
                continue
            inside = s >= self.xs[i]
            x0 = dr.select(inside, self.xs[i], x0)
            v0 = [dr.select(inside, a, c) for a, c in zip(self.ys[i], v0)]
            m = [dr.select(inside, (b - a) * iw, c) for a, b, c in zip(self.ys[i], self.ys[i + 1], m)]
        last = s >= self.xs[-1]
        x0 = dr.select(last, self.xs[-1], x0)
        v0 = [dr.select(last, a, c) for a, c in zip(self.ys[-1], v0)]
        m = [dr.select(last, 0.0, c) for c in m]
        return x0, v0, m

    def next_knot(self, s, rising, limit):
        """The first knot strictly past s in the direction of travel (rising: above s, else below)
        and not past ``limit``; ``limit`` where there is none."""
        out = mi.Float(limit)
        for x in self.xs:
            ahead = dr.select(rising, (x > s) & (x < out), (x < s) & (x > out))
            out = dr.select(ahead, x, out)
        return out


@dr.syntax
def integrate_piece(table, a, ua, ub, l, scale, panel_depth, active):
    """(tau, C rgb): optical depth and emission (seen from the piece's front) over u in [ua, ub]
    of a stretch of length l, where the data (the cubic a) stays within one linear segment of the
    transfer function."""
    x0, v0, m = table.segment_at(cubic(a, 0.5 * (ua + ub)))
    sig0, sig_m = v0[3] * scale, m[3] * scale
    tau = l * linear_extinction_depth(a, x0, sig0, sig_m, ua, ub)
    panels = mi.UInt32(dr.clip(dr.ceil(tau / panel_depth), 1.0, float(MAX_PANELS)))
    width = (ub - ua) / mi.Float(panels)
    C = [mi.Float(0.0)] * 3
    j = mi.UInt32(0)
    active = mi.Bool(active) & (ub > ua)
    while dr.hint(active & (j < panels), label="dvr: split panels"):
        start = dr.fma(mi.Float(j), width, ua)
        for node, weight in zip(GL_NODES, GL_WEIGHTS):
            u = dr.fma(node, width, start)
            s = cubic(a, u)
            sigma = dr.maximum(dr.fma(sig_m, s - x0, sig0), 0.0)
            T = dr.exp(-l * linear_extinction_depth(a, x0, sig0, sig_m, ua, u))
            w = weight * width * l * sigma * T
            C = [dr.fma(w, dr.clip(dr.fma(m[i], s - x0, v0[i]), 0.0, 1.0), C[i]) for i in range(3)]
        j += 1
    return tau, C


@dr.syntax
def integrate_monotone(table, a, u0, u1, l, scale, panel_depth, active):
    """(tau, C rgb) over u in [u0, u1], where the cubic is monotone: pieces between the control
    points it crosses, in the order it crosses them (each knot at most once: the next one is
    sought past the last one crossed, so the loop ends), composited front to back."""
    f1 = cubic(a, u1)
    s = cubic(a, u0)
    rising = f1 >= s
    tau, C = mi.Float(0.0), [mi.Float(0.0)] * 3
    u = mi.Float(u0)
    pieces = mi.UInt32(0)
    active = mi.Bool(active) & (u1 > u0)
    while dr.hint(active, label="dvr: split pieces"):
        x = table.next_knot(s, rising, f1)
        passes = dr.select(rising, x < f1, x > f1)
        ub = dr.maximum(dr.select(passes, crossing(a, u, u1, x), u1), u)
        tau_p, C_p = integrate_piece(table, a, u, ub, l, scale, panel_depth, active)
        tau, C = behind(tau, C, tau_p, C_p)
        u, s = ub, x
        pieces += 1
        active &= passes & (pieces <= table.count)
    return tau, C


def integrate_cell(table, a, l, scale, panel_depth, active):
    """(tau, C rgb) over a stretch of length l inside one cell, the data along it the cubic a in
    u = t / l in [0, 1]: split at its turning points, then at control points."""
    e0, e1 = turning_points(a, mi.Float(1.0))
    tau, C = mi.Float(0.0), [mi.Float(0.0)] * 3
    for lo, hi in ((mi.Float(0.0), e0), (e0, e1), (e1, mi.Float(1.0))):
        tau_p, C_p = integrate_monotone(table, a, lo, hi, l, scale, panel_depth, active)
        tau, C = behind(tau, C, tau_p, C_p)
    return tau, C


def panel_depth_for(tolerance):
    """The optical depth of a quadrature panel for a tolerance, (8! tolerance / 10)^(1/8), at
    most 1: a heuristic, not a bound. 4-point Gauss-Legendre integrates c sigma (degree 6)
    exactly and misses the exponential's terms from about depth^8 / 8! on. Measured: the results
    did not change between tolerances 1e-2 and 1e-6 (float32's floor dominates,
    docs/quadrature.md)."""
    return min(1.0, (math.factorial(8) * tolerance / 10.0) ** 0.125)
