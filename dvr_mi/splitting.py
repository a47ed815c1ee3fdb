"""Analytic ray splitting: the emission-absorption integral over one trilinear cell, where the
data along the ray is a cubic, classified by a piecewise-linear transfer function, to an error
bound per piece.

The cell's stretch of the ray is cut where the cubic turns (:func:`dvr_mi.cells.turning_points`)
and where it crosses a control point of the transfer function (:func:`dvr_mi.cells.crossing`).
On each piece the transfer function is one linear segment, so the extinction is a cubic in t and
the optical depth is exact (:func:`dvr_mi.cells.linear_extinction_depth`). The emission is
integrated by parts (sigma T = -dT/dt):

    int c sigma T dt = c(a) - c(b) T(b) + int c'(t) T(t) dt,

exact but for the last integral, whose integrand is zero where the colour is constant and
otherwise c' (a quadratic in t) times T. That one is 4-point Gauss-Legendre on P equal panels,
P doubled until a bound on the quadrature error (:func:`emission_error_bound`) is within the
piece's share of the ray's budget (:func:`piece_room`). Weiss and Westermann, "Analytic Ray
Splitting for Controlled Precision DVR" (EuroVis 2021), split the same way; their node counts
are clamped to [2, 100] without a bound per ray.

Everything here is float64 (``mi.Float64``, on every backend): the cubic's coefficients are sums
of eight products that cancel (a band 1/100 of the data range wide is crossed where the data
is known to 1e-7 of its range in float32, so a crossing moves by 1e-5 of the band, measured
1.2e-4 of the radiance on the MRI head), and so are the emission's two end terms.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from .cells import crossing, cubic, linear_extinction_depth, turning_points
from .constants import KernelConstants
from .knots import inverse_widths
from .preintegration import GL_NODES, GL_WEIGHTS

#: Most control points a transfer function may have for ``split`` (each piece scans them all).
MAX_SPLIT_KNOTS = 32

#: Most quadrature panels on one piece (a bound not met with these many is counted, not hidden:
#: :func:`integrate_piece` returns it).
MAX_PANELS = 1024

#: Halvings of a crossing's bracket before its secant step: 12 leave 2.4e-4 of the piece, the
#: secant step's error is then ~(f'' / 2 f') 6e-8 of it, and a crossing misplaced by e moves the
#: integral by ~e^2 times the jump in the transfer function's slope (below 1e-12 here).
CROSSING_HALVINGS = 12

#: Bernstein ellipses E_rho the error bound tries: (rho, the semi-major axis (rho + 1 / rho) / 2,
#: the 4-node Gauss-Legendre factor 64 / (15 (rho^2 - 1) rho^8)), after Trefethen, "Is Gauss
#: quadrature better than Clenshaw-Curtis?" (SIAM Review 2008), Theorem 4.5: on [-1, 1], for f
#: analytic inside E_rho with |f| <= M there, |I - I_n| <= 64 M / (15 (rho^2 - 1) rho^(2n)).
ELLIPSES = tuple((r, 0.5 * (r + 1.0 / r), 64.0 / (15.0 * (r * r - 1.0) * r ** 8))
                 for r in (2.0, 4.0, 8.0, 16.0, 64.0))


def real(x=0.0):
    """A float64 lane value (the arithmetic of this module)."""
    return mi.Float64(x)


def behind(tau, C, tau_p, C_p):
    """(tau, C rgb) of what lies in front (tau, C) followed by a piece (tau_p, C_p): the piece's
    emission attenuated by the transmittance in front of it.

    Worked numbers: (ln 2, [0.5] * 3) then (ln 2, [0.5] * 3) gives (ln 4, [0.75] * 3)."""
    T = dr.exp(-tau)
    return tau + tau_p, [dr.fma(T, C_p[i], C[i]) for i in range(3)]


class KnotTable:
    """A transfer function's control points as the splitting reads them, in float64: knots xs
    (kernel constants, sorted, the host's float64 values), per knot its values (r, g, b,
    extinction; read from the medium's differentiable ``transfer_function.values``), per segment
    its inverse width; built once per render (before tracing)."""

    def __init__(self, xs, values, channels=4):
        xs = np.asarray(xs, np.float64)
        iw = inverse_widths(xs)
        c = KernelConstants([*xs, *[0.0 if w is None else w for w in iw]], mi.Float64)
        self.xs = [c[i] for i in range(len(xs))]
        self.iw = [None if w is None else c[len(xs) + i] for i, w in enumerate(iw)]
        self.count = len(xs)
        self.ys = [[real(dr.gather(mi.Float, values, mi.UInt32(channels * i + j))) for j in range(channels)]
                   for i in range(len(xs))]

    def segment_at(self, s):
        """(x0, values at x0, slopes) of the linear piece holding data value s (clamped beyond
        the ends: slope 0), each a list of 4 channels (r, g, b, extinction)."""
        x0 = self.xs[0]
        v0 = list(self.ys[0])
        m = [real(0.0)] * 4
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
        out = real(limit)
        for x in self.xs:
            ahead = dr.select(rising, (x > s) & (x < out), (x < s) & (x > out))
            out = dr.select(ahead, x, out)
        return out


class PieceBound:
    """What bounds the integrand c'(u) T(u) of a piece u in [ua, ua + W] (the data the cubic a,
    the extinction rate l (sigma0 + slope (s - x0)) per unit u): the bounds D1, D2, D3 of |s'|,
    |s''|, |s'''| on the piece, and of the optical depth's Taylor coefficients about any point
    of it (tau1 <= l sigma_max, |tau_k| <= l |slope| D_(k-1) / k!)."""

    def __init__(self, a, ua, W, l, sig_m, sig_max):
        _, a1, a2, a3 = a
        b1 = dr.fma(dr.fma(3.0 * a3, ua, 2.0 * a2), ua, a1)          # s'(ua)
        b2 = dr.fma(3.0 * a3, ua, a2)                                  # s''(ua) / 2
        b3 = dr.abs(a3)
        self.W = W
        self.D1 = dr.abs(b1) + W * (2.0 * dr.abs(b2) + 3.0 * b3 * W)
        self.D2 = 2.0 * dr.abs(b2) + 6.0 * b3 * W
        self.D3 = 6.0 * b3
        rate = l * dr.abs(sig_m)
        self.tau = (l * sig_max, rate * self.D1 / 2.0, rate * self.D2 / 6.0, rate * self.D3 / 24.0)


def emission_error_bound(pb: PieceBound, depth, h):
    """A bound on the error of 4-point Gauss-Legendre on panels of half-width h (in u) for
    int s'(u) T(u) du over the piece (per unit colour slope): Trefethen's bound on each panel,
    the panel's Bernstein ellipse E_rho (semi-major axis h A) holding |s'| <= S(hA) =
    D1 + D2 hA + D3 (hA)^2 / 2 and |T| <= exp(tau1 hA + ... + tau4 (hA)^4) =: exp(E), or, since the
    rule integrates s' exactly, |T - 1| <= exp(depth + E) - 1; summed over the panels (W / 2h of
    them) and minimised over the ellipses of :data:`ELLIPSES`.

    Worked numbers: s = u (D1 = 1, D2 = D3 = 0) on W = 1, no extinction: 0 for any h."""
    t1, t2, t3, t4 = pb.tau
    best = real(dr.inf)
    grow = dr.exp(dr.minimum(depth, 700.0))                # exp(depth + E) = grow exp(E)
    for _, A, G in ELLIPSES:
        r = h * A
        S = dr.fma(r, dr.fma(0.5 * r, pb.D3, pb.D2), pb.D1)
        e = dr.exp(r * dr.fma(r, dr.fma(r, dr.fma(r, t4, t3), t2), t1))
        M = S * dr.minimum(e, dr.fma(grow, e, -1.0))
        best = dr.minimum(best, 0.5 * pb.W * G * M)
    return best


def piece_room(depth):
    """The error a piece of optical depth ``depth`` may make, per unit of the ray's allowance
    (tolerance x max(L so far, 1e-3)), seen from its front: 1 - exp(-depth), its share of the
    transmittance. An error e made behind transmittance T reaches the pixel as T e, and these
    shares T (1 - exp(-depth)) sum to 1 - T_end <= 1 over the ray, whatever lies in which
    medium; L so far never exceeds the final L.

    Worked numbers: depth ln 2 gives 0.5; depth 1e-6 gives 1e-6 (the series: no cancellation)."""
    return dr.select(depth < 1e-4, depth * dr.fma(-0.5, depth, 1.0), 1.0 - dr.exp(-depth))


@dr.syntax
def panels_for(pb: PieceBound, depth, weight, active):
    """(panels, met): the fewest panels P (a power of 2, at most :data:`MAX_PANELS`) whose
    :func:`emission_error_bound` times ``weight`` (max over channels of |colour slope| /
    allowed error) is within :func:`piece_room`; 0 panels where the colour is constant."""
    room = piece_room(depth)
    panels = dr.select(active & (weight > 0.0), mi.UInt32(1), mi.UInt32(0))
    # depth 0: T = 1 on the piece, where one panel is exact (c' is a quadratic)
    over = (panels > 0) & (depth > 0.0) & (weight * emission_error_bound(pb, depth, 0.5 * pb.W) > room)
    grow = mi.Bool(over)
    while dr.hint(grow, label="dvr: split panel count"):
        panels *= 2
        over = weight * emission_error_bound(pb, depth, pb.W / (2.0 * real(panels))) > room
        grow &= over & (panels < MAX_PANELS)
    return panels, ~over


def integrate_piece(table, a, ua, ub, l, scale, allow, active):
    """(tau, C rgb, bound met) over u in [ua, ub] of a stretch of length l, where the data (the
    cubic a) stays within one linear segment of the transfer function. ``allow``: per channel
    the error allowed per unit of transmittance share (tolerance x max(L so far, 1e-3)), or None
    for the optical depth alone (shadow rays: C None)."""
    x0, v0, m = table.segment_at(cubic(a, 0.5 * (ua + ub)))
    sig0, sig_m = v0[3] * scale, m[3] * scale
    tau = l * linear_extinction_depth(a, x0, sig0, sig_m, ua, ub)
    if allow is None:
        return tau, None, mi.Bool(True)
    # no extinction, no emission (the by-parts terms would cancel only to round-off)
    C, met = piece_emission(a, ua, ub, l, (x0, v0, m, sig0, sig_m), tau, allow, active & (tau > 0.0))
    return tau, [dr.select(tau > 0.0, c, 0.0) for c in C], met


@dr.syntax
def piece_emission(a, ua, ub, l, segment, tau, allow, active):
    """(C rgb, bound met): the emission of a piece of optical depth tau seen from its front, by
    parts, c(ua) - c(ub) T(ub) + int c'(u) T(u) du with c' = m_c s'(u), the integral on the
    panels of :func:`panels_for` (``segment``: the transfer function's linear piece, x0, its
    values v0 and slopes m, and the scaled extinction sig0 and slope sig_m)."""
    x0, v0, m, sig0, sig_m = segment
    sa, sb = cubic(a, ua), cubic(a, ub)
    T_end = dr.exp(-tau)
    C = [dr.fma(m[i], sa - x0, v0[i]) - dr.fma(m[i], sb - x0, v0[i]) * T_end for i in range(3)]
    sig_max = dr.maximum(dr.fma(sig_m, sa - x0, sig0), dr.fma(sig_m, sb - x0, sig0))
    pb = PieceBound(a, ua, ub - ua, l, sig_m, dr.maximum(sig_max, 0.0))
    weight = dr.maximum(dr.maximum(dr.abs(m[0]) / allow[0], dr.abs(m[1]) / allow[1]), dr.abs(m[2]) / allow[2])
    panels, met = panels_for(pb, tau, weight, active & (ub > ua))
    width = (ub - ua) / real(dr.maximum(panels, 1))
    _, a1, a2, a3 = a
    g = real(0.0)
    j = mi.UInt32(0)
    while dr.hint(j < panels, label="dvr: split panels"):
        start = dr.fma(real(j), width, ua)
        for node, w in zip(GL_NODES, GL_WEIGHTS):
            u = dr.fma(node, width, start)
            slope = dr.fma(dr.fma(3.0 * a3, u, 2.0 * a2), u, a1)
            g = dr.fma(w * width * slope, dr.exp(-l * linear_extinction_depth(a, x0, sig0, sig_m, ua, u)), g)
        j += 1
    return [dr.fma(m[i], g, C[i]) for i in range(3)], met


@dr.syntax
def integrate_monotone(table, a, u0, u1, l, scale, allow, active):
    """(tau, C rgb, bound met) over u in [u0, u1], where the cubic is monotone: pieces between the
    control points it crosses, in the order it crosses them (each knot at most once: the next one
    is sought past the last one crossed, so the loop ends), composited front to back."""
    f1 = cubic(a, u1)
    s = cubic(a, u0)
    rising = f1 >= s
    tau, C, met = real(0.0), [real(0.0)] * 3, mi.Bool(True)
    u = real(u0)
    pieces = mi.UInt32(0)
    active = mi.Bool(active) & (u1 > u0)
    while dr.hint(active, label="dvr: split pieces"):
        x = table.next_knot(s, rising, f1)
        passes = dr.select(rising, x < f1, x > f1)
        ub = dr.maximum(dr.select(passes, crossing(a, u, u1, x, CROSSING_HALVINGS), u1), u)
        tau_p, C_p, met_p = integrate_piece(table, a, u, ub, l, scale, allow, active)
        if dr.hint(allow is None, mode="scalar"):
            tau += tau_p
        else:
            tau, C = behind(tau, C, tau_p, C_p)
            met &= met_p
        u, s = ub, x
        pieces += 1
        active &= passes & (pieces <= table.count)
    return tau, C, met


def integrate_cell(table, a, l, scale, allow, active):
    """(tau, C rgb, bound met) over a stretch of length l inside one cell, the data along it the
    cubic a in u = t / l in [0, 1]: split at its turning points, then at control points."""
    e0, e1 = turning_points(a, real(1.0))
    tau, C, met = real(0.0), [real(0.0)] * 3, mi.Bool(True)
    for lo, hi in ((real(0.0), e0), (e0, e1), (e1, real(1.0))):
        tau_p, C_p, met_p = integrate_monotone(table, a, lo, hi, l, scale, allow, active)
        if allow is None:
            tau += tau_p
        else:
            tau, C = behind(tau, C, tau_p, C_p)
            met &= met_p
    return tau, C, met
