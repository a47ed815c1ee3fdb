"""Analytic ray splitting: the emission-absorption integral over one trilinear cell, where the
data along the ray is a cubic, classified by a piecewise-linear transfer function, to an error
bound per piece.

The cell's stretch of the ray is cut where the cubic turns (:func:`dvr_mi.space.cells.turning_points`)
and where it crosses a control point of the transfer function (:func:`dvr_mi.space.cells.crossing`).
On each piece the transfer function is one linear interval, so the extinction is a cubic in t and
the optical depth is exact (:func:`dvr_mi.space.cells.linear_extinction_depth`). The emission is
integrated by parts (sigma T = -dT/dt):

    int c sigma T dt = c(a) - c(b) T(b) + int c'(t) T(t) dt,

exact but for the last integral, whose integrand is zero where the colour is constant and
otherwise c' (a quadratic in t) times T. That one is 4-point Gauss-Legendre on P equal panels,
P doubled until a bound on the quadrature error (:func:`emission_error_bound`) is within the
piece's share of the ray's budget (:func:`piece_room`). Weiss and Westermann, "Analytic Ray
Splitting for Controlled Precision DVR" (EuroVis 2021), split the same way; their node counts
are clamped to [2, 100] without a bound per ray.

Where the shading is applied at the quadrature nodes (:class:`NodeShading`), there is no bound:
Phong's lighting multiplies the emission inside the integral (:func:`shaded_emission`, the depth
still exact), and gradient opacity scales the extinction at the nodes, so the depth is summed
there too (:func:`modulated_piece`); both double their panels to an estimate.

Everything here is float64 (``mi.Float64``, on every backend): the cubic's coefficients are sums
of eight products that cancel (a band 1/100 of the data range wide is crossed where the data
is known to 1e-7 of its range in float32, so a crossing moves by 1e-5 of the band, measured
1.2e-4 of the radiance on the MRI head), and so are the emission's two end terms.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import drjit as dr
import mitsuba as mi

from ...space.cells import cell_cubic, crossing, cubic, linear_extinction_depth, turning_points
from ..compositing import contribute
from ...core.constants import KernelConstants
from ...classification.knots import inverse_widths
from ..preintegrated.tables import GL_NODES, GL_WEIGHTS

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

#: The ellipse a piece's one panel is tried on before all of them (:func:`panels_for`).
FIRST_ELLIPSE = 0

#: Most panels of a piece's shaded emission (:func:`shaded_emission`: the lighting has kinks,
#: where an estimate from successive sums would ask for ever more). Measured on the CT head
#: with Phong (128^2, against the Phong formula at 1/128 voxel, Richardson): 4, 8, 16 panels
#: gave a mean error of 3.5e-4, 1.5e-4, 8.5e-5 and 512^2 frames of 0.77, 0.93, 1.22 s.
MAX_SHADED_PANELS = 16

#: 2-point Gauss-Legendre on [0, 1]: the estimate beside the 4-point sum of a shaded piece
#: (:func:`shaded_emission`).
GL2_NODES = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))
GL2_WEIGHTS = (0.5, 0.5)


def real(x=0.0):
    """A float64 lane value (the arithmetic of this module)."""
    return mi.Float64(x)


def behind(tau, T, C, tau_p, T_p, C_p):
    """(tau, T, C rgb) of what lies in front (optical depth tau, transmittance T = exp(-tau),
    emission C) followed by a piece (tau_p, T_p, C_p): the piece's emission attenuated by the
    transmittance in front of it.

    Worked numbers: (ln 2, 0.5, [0.5] * 3) then (ln 2, 0.5, [0.5] * 3) gives
    (ln 4, 0.25, [0.75] * 3)."""
    return tau + tau_p, T * T_p, [dr.fma(T, C_p[i], C[i]) for i in range(3)]


class KnotInterval(NamedTuple):
    """The transfer function between two neighbouring knots, where it is linear in the data:
    ``x0`` (the first knot's data value), ``values`` there and ``slopes`` per data unit, each
    four channels (r, g, b, extinction x scale)."""
    x0: object
    values: list
    slopes: list


class KnotTable:
    """A transfer function as the splitting reads it, in float64: its knots xs (kernel constants,
    sorted, the host's float64 values) and inverse interval widths, and the medium's
    differentiable parameters, the control points' values (r, g, b, extinction; flat K x 4) and
    the scale, read where a piece needs them (in an adjoint pass, inside the loop body that
    backpropagates: Dr.Jit's derivatives do not cross a loop's boundary)."""

    def __init__(self, xs, values, scale, channels=4):
        xs = np.asarray(xs, np.float64)
        iw = inverse_widths(xs)
        self.count, self.host_xs = len(xs), xs
        self.knots = KernelConstants(list(xs), mi.Float64)
        self.xs = [self.knots[i] for i in range(self.count)]
        self.inverse_widths = KernelConstants([0.0 if w is None else w for w in iw] + [0.0], mi.Float64)
        self.values, self.scale_values, self.channels = values, scale, channels

    def scale(self, lanes):
        """The medium's extinction scale (one value, or one per lane), for ``lanes`` lanes."""
        idx = dr.zeros(mi.UInt32, lanes) if dr.width(self.scale_values) == 1 else \
            dr.arange(mi.UInt32, dr.width(self.scale_values))
        return real(dr.gather(mi.Float, self.scale_values, idx, mode=dr.ReduceMode.Expand))

    def interval_index(self, s):
        """The linear interval holding data value s: the last knot at or below s (of equal knots, the
        last), -1 below the first.

        Worked numbers: knots 0, 1, 1, 2 and s = 1 give 2; s = -1 gives -1."""
        i = mi.Int32(-1)
        for x in self.xs:
            i += dr.select(s >= x, 1, 0)
        return i

    def interval(self, i) -> KnotInterval:
        """The transfer function's linear interval i (:meth:`interval_index`; clamped beyond the
        ends: slope 0), gathered from the parameters (reverse-mode scatters accumulate per thread:
        ``dr.ReduceMode.Expand``)."""
        top = self.count - 1
        lo, hi = mi.UInt32(dr.clip(i, 0, top)), mi.UInt32(dr.clip(i + 1, 0, top))
        x0 = dr.gather(mi.Float64, self.knots.array, lo)
        iw = dr.gather(mi.Float64, self.inverse_widths.array, lo)
        read = [[real(dr.gather(mi.Float, self.values, self.channels * k + c, mode=dr.ReduceMode.Expand))
                 for c in range(4)] for k in (lo, hi)]
        m = [(b - a) * iw for a, b in zip(*read)]
        v0 = read[0]
        scale = self.scale(dr.width(i))
        v0[3], m[3] = v0[3] * scale, m[3] * scale
        return KnotInterval(x0, v0, m)

    def knot_between(self, lo, hi):
        """Whether a knot lies strictly between lo and hi.

        Worked numbers: knots 0, 1, 2: (0.5, 1.5) yes, (1, 2) no."""
        out = mi.Bool(False)
        for x in self.xs:
            out |= (x > lo) & (x < hi)
        return out

    def next_knot(self, s, rising, limit):
        """The first knot strictly past s in the direction of travel (rising: above s, else below)
        and not past ``limit``; ``limit`` where there is none."""
        out = real(limit)
        for x in self.xs:
            ahead = dr.select(rising, (x > s) & (x < out), (x < s) & (x > out))
            out = dr.select(ahead, x, out)
        return out


class Cell:
    """One cell's stretch of a ray (read only inside the loops below): the 8 corners' indices in
    the flat data array ``values`` (i, j, k = corner along x, y, z; index 4 i + 2 j + k), the cell
    coordinates p of the stretch's start, its extent dl (u in [0, 1] spans the stretch) and its
    length l."""

    def __init__(self, values, index, p, dl, l):
        self.values, self.index, self.p, self.dl, self.l = values, index, p, dl, l

    def corners(self):
        """c[i][j][k], float64, gathered (in an adjoint pass attached to the data)."""
        v = [real(dr.gather(mi.Float, self.values, idx, mode=dr.ReduceMode.Expand)) for idx in self.index]
        return [[[v[4 * i + 2 * j + k] for k in (0, 1)] for j in (0, 1)] for i in (0, 1)]

    def cubic(self, corners=None):
        """The data along the stretch, a cubic in u (:func:`dvr_mi.space.cells.cell_cubic`)."""
        return cell_cubic(self.corners() if corners is None else corners, self.p, self.dl)


@dataclass
class StepSum:
    """The pieces of one step so far, front to back (Dr.Jit loop state): their optical depth,
    their emission seen from the step's front (r, g, b), whether every piece's error bound was
    met, in a forward-mode adjoint pass the image tangent so far (the variant's channels), and
    their transmittance exp(-tau) (kept where the sum holds emission; 1 in an optical depth
    alone)."""
    tau: object
    C: list
    met: object
    tangent: mi.Spectrum
    T: object

    @staticmethod
    def start() -> "StepSum":
        return StepSum(real(0.0), [real(0.0)] * 3, mi.Bool(True), mi.Spectrum(0.0), real(1.0))

    def then(self, tau_p, C_p=None, met_p=True, tangent=None, T_p=None) -> "StepSum":
        """This followed by a piece (tau_p, C_p) (:func:`behind`, T_p = exp(-tau_p) where the
        piece computed it; C_p None: optical depth only)."""
        tangent = self.tangent if tangent is None else tangent
        if C_p is None:
            return StepSum(self.tau + tau_p, self.C, self.met & met_p, tangent, self.T)
        tau, T, C = behind(self.tau, self.T, self.C, tau_p, dr.exp(-tau_p) if T_p is None else T_p, C_p)
        return StepSum(tau, C, self.met & met_p, tangent, T)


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
        self.tau = (l * sig_max, 0.5 * rate * self.D1, rate * self.D2 * (1.0 / 6.0), rate * self.D3 * (1.0 / 24.0))


def emission_error_bound(pb: PieceBound, depth, h, ellipses=ELLIPSES):
    """A bound on the error of 4-point Gauss-Legendre on panels of half-width h (in u) for
    int s'(u) T(u) du over the piece (per unit colour slope): Trefethen's bound on each panel,
    the panel's Bernstein ellipse E_rho (semi-major axis h A) holding |s'| <= S(hA) =
    D1 + D2 hA + D3 (hA)^2 / 2 and |T| <= exp(tau1 hA + ... + tau4 (hA)^4) =: exp(E), or, since the
    rule integrates s' exactly, |T - 1| <= exp(depth + E) - 1; summed over the panels (W / 2h of
    them) and minimised over ``ellipses`` (those of :data:`ELLIPSES`; each alone gives a bound).

    Worked numbers: s = u (D1 = 1, D2 = D3 = 0) on W = 1, no extinction: 0 for any h."""
    t1, t2, t3, t4 = pb.tau
    best = real(dr.inf)
    grow = dr.exp(dr.minimum(depth, 700.0))                # exp(depth + E) = grow exp(E)
    for _, A, G in ellipses:
        r = h * A
        S = dr.fma(r, dr.fma(0.5 * r, pb.D3, pb.D2), pb.D1)
        e = dr.exp(r * dr.fma(r, dr.fma(r, dr.fma(r, t4, t3), t2), t1))
        M = S * dr.minimum(e, dr.fma(grow, e, -1.0))
        best = dr.minimum(best, 0.5 * pb.W * G * M)
    return best


def piece_room(depth, T=None):
    """The error a piece of optical depth ``depth`` may make, per unit of the ray's allowance
    (tolerance x max(L so far, 1e-3)), seen from its front: 1 - exp(-depth), its share of the
    transmittance. An error e made behind transmittance T reaches the pixel as T e, and these
    shares T (1 - exp(-depth)) sum to 1 - T_end <= 1 over the ray, whatever lies in which
    medium; L so far never exceeds the final L.

    ``T``: exp(-depth), where the caller has it.

    Worked numbers: depth ln 2 gives 0.5; depth 1e-6 gives 1e-6 (the series: no cancellation)."""
    return dr.select(depth < 1e-4, depth * dr.fma(-0.5, depth, 1.0), 1.0 - (dr.exp(-depth) if T is None else T))


@dr.syntax
def panels_for(pb: PieceBound, depth, weight, active, T=None):
    """(panels, met): the fewest panels P (a power of 2, at most :data:`MAX_PANELS`) whose
    :func:`emission_error_bound` times ``weight`` (max over channels of |colour slope| /
    allowed error) is within :func:`piece_room` (``T``: exp(-depth), where the caller has it);
    0 panels where the colour is constant."""
    room = piece_room(depth, T)
    panels = dr.select(active & (weight > 0.0), mi.UInt32(1), mi.UInt32(0))
    # depth 0: T = 1 on the piece, where one panel is exact (c' is a quadratic); one panel is
    # tried on one ellipse first (most pieces need no more), then on all of them
    over = (panels > 0) & (depth > 0.0) & \
        (weight * emission_error_bound(pb, depth, 0.5 * pb.W, ELLIPSES[FIRST_ELLIPSE:FIRST_ELLIPSE + 1]) > room)
    if over:
        over = weight * emission_error_bound(pb, depth, 0.5 * pb.W) > room
    grow = mi.Bool(over)
    while dr.hint(grow, label="dvr: split panel count"):
        panels *= 2
        over = weight * emission_error_bound(pb, depth, pb.W / (2.0 * real(panels))) > room
        grow &= over & (panels < MAX_PANELS)
    return panels, ~over


class Stretch(NamedTuple):
    """A ray's stretch inside one cell, as its pieces are integrated: the transfer function's
    ``table`` (:class:`KnotTable`), the data along the stretch, the cubic ``a`` in u = t / l in
    [0, 1], its length ``l``, and ``inv_allow``: per channel 1 / the error allowed per unit of
    transmittance share (1 / (tolerance x max(L so far, 1e-3))), then 1 / the tolerance, or None
    for the optical depth alone (shadow rays). ``light``: the shading at the quadrature nodes
    (:class:`NodeShading`: the lighting, :func:`shaded_emission`; gradient opacity,
    :func:`modulated_piece`), None: emission by parts. ``replay``: an adjoint pass
    (:func:`replay_piece`), with the stretch's ``cell`` (:class:`Cell`) read again for it."""
    table: object
    a: tuple
    l: object
    inv_allow: object
    light: object = None
    replay: object = None
    cell: object = None


class Piece(NamedTuple):
    """A piece u in [ua, ub] of a stretch of length ``l`` along which the data, the cubic ``a``,
    stays within one linear ``interval`` of the transfer function ((x0, its values v0, their
    slopes m), the extinction scaled: :meth:`KnotTable.interval`)."""
    a: tuple
    ua: object
    ub: object
    l: object
    interval: tuple


def integrate_piece(stretch: Stretch, ua, ub, acc: StepSum, active, reach=None) -> StepSum:
    """``acc`` followed by the piece u in [ua, ub] of the ``stretch``, where the data stays
    within one linear interval of the transfer function. ``reach``: (lowest, highest) data value
    on the piece; None: its ends' values (a monotone piece)."""
    table, a, l, inv_allow, light = stretch.table, stretch.a, stretch.l, stretch.inv_allow, stretch.light
    i = table.interval_index(cubic(a, 0.5 * (ua + ub)))
    if stretch.replay is not None:
        return replay_piece(stretch, i, ua, ub, acc, active, reach)
    x0, v0, m = table.interval(i)
    piece = Piece(a, ua, ub, l, (x0, v0, m))
    if light is not None and light.modulated:
        tau, C, met = modulated_piece(piece, inv_allow, active, light)
        return acc.then(tau, C, met)
    tau = l * linear_extinction_depth(a, x0, v0[3], m[3], ua, ub)
    if inv_allow is None:
        return acc.then(tau)
    # no extinction, no emission (the by-parts terms would cancel only to round-off)
    T_end = dr.exp(-tau)
    if light is None:
        C, met = piece_emission(piece, tau, T_end, inv_allow, active & (tau > 0.0), reach)
    else:
        C, met = shaded_emission(piece, tau, T_end, inv_allow, active & (tau > 0.0), light)
    return acc.then(tau, [dr.select(tau > 0.0, c, 0.0) for c in C], met, T_p=T_end)


def emission_ends(piece: Piece, T_end):
    """The exact terms c(ua) - c(ub) T(ub) of a piece's emission by parts (r, g, b; T_end: the
    piece's transmittance T(ub))."""
    x0, v0, m = piece.interval
    sa, sb = cubic(piece.a, piece.ua), cubic(piece.a, piece.ub)
    return [dr.fma(m[i], sa - x0, v0[i]) - dr.fma(m[i], sb - x0, v0[i]) * T_end for i in range(3)]


def piece_panels(piece: Piece, tau, T_end, inv_allow, active, reach=None):
    """(panels, met) of a piece's emission integral (:func:`panels_for`, the piece's bound; the
    extinction's largest value at an end of ``reach``, the data's range on the piece, its ends'
    values where None; T_end = exp(-tau))."""
    a, ua, ub, l, (x0, v0, m) = piece
    sa, sb = (cubic(a, ua), cubic(a, ub)) if reach is None else reach
    sig_max = dr.maximum(dr.fma(m[3], sa - x0, v0[3]), dr.fma(m[3], sb - x0, v0[3]))
    pb = PieceBound(a, ua, ub - ua, l, m[3], dr.maximum(sig_max, 0.0))
    weight = dr.maximum(dr.maximum(dr.abs(m[0]) * inv_allow[0], dr.abs(m[1]) * inv_allow[1]),
                        dr.abs(m[2]) * inv_allow[2])
    return panels_for(pb, tau, weight, active & (ub > ua), T_end)


def panel_sum(a, ua, width, start, l, interval):
    """4-point Gauss-Legendre of s'(u) T(u) on the panel [start, start + width] of a piece that
    starts at ua (T from ua)."""
    x0, v0, m = interval
    _, a1, a2, a3 = a
    g = real(0.0)
    for node, w in zip(GL_NODES, GL_WEIGHTS):
        u = dr.fma(node, width, start)
        slope = dr.fma(dr.fma(3.0 * a3, u, 2.0 * a2), u, a1)
        g = dr.fma(w * width * slope, dr.exp(-l * linear_extinction_depth(a, x0, v0[3], m[3], ua, u)), g)
    return g


@dr.syntax
def piece_emission(piece: Piece, tau, T_end, inv_allow, active, reach=None):
    """(C rgb, bound met): the emission of a piece of optical depth tau (T_end = exp(-tau)) seen
    from its front, by parts, c(ua) - c(ub) T(ub) + int c'(u) T(u) du with c' = m_c s'(u), the
    integral on the panels of :func:`panels_for` (``interval``: the transfer function's linear
    piece, x0, its values v0 and slopes m, extinction scaled)."""
    a, ua, ub, l, interval = piece
    C = emission_ends(piece, T_end)
    panels, met = piece_panels(piece, tau, T_end, inv_allow, active, reach)
    width = (ub - ua) / real(dr.maximum(panels, 1))
    g = real(0.0)
    j = mi.UInt32(0)
    while dr.hint(j < panels, label="dvr: split panels"):
        g += panel_sum(a, ua, width, dr.fma(real(j), width, ua), l, interval)
        j += 1
    _, _, m = interval
    return [dr.fma(m[i], g, C[i]) for i in range(3)], met


class NodeShading:
    """The shading at a ray's quadrature nodes, for a rule that shades its own nodes:
    ``factors(p, active)`` -> (F, G) at world points (:meth:`dvr_mi.render.shading.Emission.node_factors`:
    the lighting factor of the colour, the gradient-opacity factor of the extinction, each None
    where the mode has none; ``lit``, ``modulated`` say which it has), bound by :meth:`on` to one
    cell stretch of the ray: u in [0, 1] of the stretch that starts at world t and is l long
    (float64 in, evaluated at the float32 point ray(t + u l)); a call gives F as 3 float64
    channels (a monochromatic F in all three) and G in float64, or None."""

    def __init__(self, factors, lit, modulated, ray, t=None, l=None):
        self.factors, self.lit, self.modulated, self.ray, self.t, self.l = factors, lit, modulated, ray, t, l

    def on(self, t, l) -> "NodeShading":
        return NodeShading(self.factors, self.lit, self.modulated, self.ray, t, l)

    def __call__(self, u, active):
        F, G = self.factors(self.ray(mi.Float(dr.fma(u, self.l, self.t))), active)
        n = dr.size_v(mi.Spectrum)
        return (None if F is None else [real(F[min(c, n - 1)]) for c in range(3)],
                None if G is None else real(G))


def shaded_panel(piece: Piece, width, start, light, active, nodes=GL_NODES, weights=GL_WEIGHTS):
    """Gauss-Legendre (``nodes``, ``weights`` on [0, 1]) of the shaded emission
    c(s) F sigma(s) T l on the panel [start, start + width] of the piece (T from its start ua;
    r, g, b)."""
    a, ua, _, l, (x0, v0, m) = piece
    out = [real(0.0)] * 3
    for node, w in zip(nodes, weights):
        u = dr.fma(node, width, start)
        ds = cubic(a, u) - x0
        k = (w * l) * width * dr.fma(m[3], ds, v0[3]) * \
            dr.exp(-l * linear_extinction_depth(a, x0, v0[3], m[3], ua, u))
        F, _ = light(u, active)
        out = [dr.fma(k * F[c], dr.fma(m[c], ds, v0[c]), out[c]) for c in range(3)]
    return out


@dr.syntax
def shaded_sum(piece: Piece, light, panels, active, nodes=GL_NODES, weights=GL_WEIGHTS):
    """Gauss-Legendre sums (:func:`shaded_panel`, r, g, b) of a piece's shaded emission on
    ``panels`` equal panels."""
    ua, ub = piece.ua, piece.ub
    width = (ub - ua) / real(dr.maximum(panels, 1))
    g = [real(0.0)] * 3
    j = mi.UInt32(0)
    while dr.hint(active & (j < panels), label="dvr: split shaded panels"):
        p = shaded_panel(piece, width, dr.fma(real(j), width, ua), light, active, nodes, weights)
        g = [g[c] + p[c] for c in range(3)]
        j += 1
    return g


def sums_gap(g, h, inv_allow):
    """max over channels of |g - h| / the allowed error."""
    return dr.maximum(dr.maximum(dr.abs(g[0] - h[0]) * inv_allow[0], dr.abs(g[1] - h[1]) * inv_allow[1]),
                      dr.abs(g[2] - h[2]) * inv_allow[2])


@dr.syntax
def shaded_emission(piece: Piece, tau, T_end, inv_allow, active, light: NodeShading):
    """(C rgb, estimate met): a piece's emission with the shading at the quadrature nodes,
    int c(s) F(u) sigma(s) T(u) l du (F: ``light``), where the lighting is not a polynomial (and
    has kinks: where N . L or R . V changes sign, where the gradient falls below the flat
    threshold), so there is no by-parts form and no bound. 4-point Gauss-Legendre on one panel,
    kept where the 2-point sum differs from it by no more than the piece's room
    (:func:`piece_room`, per unit of the allowance: the 2-point error, far above the 4-point
    one where the integrand is smooth, stands for it); else on P = 2, 4, ... panels until two
    successive sums differ by no more than the room, at most :data:`MAX_SHADED_PANELS` (a
    piece that still differs is not met). An estimate, not the bound of
    :func:`piece_emission`."""
    room = piece_room(tau, T_end)
    panels = mi.UInt32(1)
    g = shaded_sum(piece, light, panels, active)
    over = active & (sums_gap(g, shaded_sum(piece, light, panels, active, GL2_NODES, GL2_WEIGHTS), inv_allow) > room)
    met = ~over
    while dr.hint(over, label="dvr: split shaded panel count"):
        panels *= 2
        finer = shaded_sum(piece, light, panels, over)
        met = sums_gap(finer, g, inv_allow) <= room
        g = finer
        over &= ~met & (panels < MAX_SHADED_PANELS)
    return g, met


def _integration_matrix(nodes):
    """A[i][k] = int_0^{x_i} l_k(x) dx for the Lagrange basis l_k of ``nodes`` on [0, 1]: the
    integral from 0 to node i of the interpolant through values at the nodes (exact for
    polynomials of degree < len(nodes))."""
    x = np.asarray(nodes, np.float64)
    A = np.zeros((len(x), len(x)))
    for k in range(len(x)):
        basis = np.poly1d([1.0])
        for m in range(len(x)):
            if m != k:
                basis *= np.poly1d([1.0, -x[m]]) / (x[k] - x[m])
        A[:, k] = basis.integ()(x)
    return A


#: :func:`_integration_matrix` of the 4-point Gauss-Legendre nodes (the depth from a panel's
#: start to each node in :func:`modulated_sums`).
GL_INTEGRATION = _integration_matrix(GL_NODES)


@dr.syntax
def modulated_sums(piece: Piece, light, panels, active):
    """(tau, C rgb) of a piece whose extinction the gradient opacity scales at the nodes,
    sigma(s) G(u), on ``panels`` equal panels: per panel 4-point Gauss-Legendre of sigma G for
    its optical depth and of c(s) F sigma G T for its emission, the depth from the panel's start
    to each node from the degree-3 interpolant of sigma G at the nodes (:data:`GL_INTEGRATION`,
    as the reference integrator does), T from the piece's start; F 1 where the mode does not
    light."""
    a, ua, ub, l, (x0, v0, m) = piece
    width = (ub - ua) / real(dr.maximum(panels, 1))
    tau, C, T0 = real(0.0), [real(0.0)] * 3, real(1.0)
    j = mi.UInt32(0)
    while dr.hint(active & (j < panels), label="dvr: split modulated panels"):
        start = dr.fma(real(j), width, ua)
        sig, col = [], []
        for node in GL_NODES:
            u = dr.fma(node, width, start)
            ds = cubic(a, u) - x0
            F, G = light(u, active)
            sig.append(dr.maximum(dr.fma(m[3], ds, v0[3]), 0.0) * G)
            col.append([dr.fma(m[c], ds, v0[c]) * (1.0 if F is None else F[c]) for c in range(3)])
        lw = l * width
        depth = real(0.0)
        for i in range(4):
            into = real(0.0)
            for k in range(4):
                into = dr.fma(float(GL_INTEGRATION[i][k]), sig[k], into)
            T = T0 * dr.exp(-lw * into)
            C = [dr.fma(GL_WEIGHTS[i] * lw * sig[i] * T, col[i][c], C[c]) for c in range(3)]
            depth = dr.fma(GL_WEIGHTS[i], sig[i], depth)
        depth = lw * depth
        T0 = T0 * dr.exp(-depth)
        tau += depth
        j += 1
    return tau, C


@dr.syntax
def modulated_piece(piece: Piece, inv_allow, active, light: NodeShading):
    """(tau, C rgb, estimate met) of a piece with gradient opacity at the nodes
    (:func:`modulated_sums`): neither its depth nor its emission is exact now, so both are
    summed on P = 1, 2, 4, ... panels until two successive sums differ by no more than the
    piece's room (:func:`piece_room`), in emission per unit of the allowance and in optical
    depth per unit of the tolerance (``inv_allow[3]``: a depth error of the tolerance's size
    changes what lies behind by that relative amount), at most :data:`MAX_SHADED_PANELS`; the
    finer sums are returned. An estimate, not a bound."""
    panels = mi.UInt32(1)
    tau, C = modulated_sums(piece, light, panels, active)
    over = mi.Bool(active)
    met = mi.Bool(True)
    while dr.hint(over, label="dvr: split modulated panel count"):
        panels *= 2
        tau_f, C_f = modulated_sums(piece, light, panels, over)
        room = piece_room(tau_f)
        met = (sums_gap(C_f, C, inv_allow) <= room) & (dr.abs(tau_f - tau) * inv_allow[3] <= room)
        tau, C = tau_f, C_f
        over &= ~met & (panels < MAX_SHADED_PANELS)
    return tau, C, met


@dr.syntax
def replay_piece(stretch: Stretch, i, ua, ub, acc: StepSum, active, reach=None) -> StepSum:
    """The adjoint side of :func:`integrate_piece` (interval ``i`` of the stretch's table) (as :func:`dvr_mi.rules.compositing.over_adjoint` is
    of a step): the piece's emission C and depth tau evaluated again attached to the parameters
    (the crossings ua, ub detached: the transfer function is continuous at its control points, so
    the boundary terms of neighbouring pieces cancel), and its contribution
    T (T_in C - B tau) propagated, T_in the transmittance in front of it within the step, B the
    radiance behind it (the step's rest, less this step's emission up to and including the
    piece). The attached values are formed inside the loop body that propagates them: once per
    panel for the panels' sum (its colour slope detached), once after it for the rest."""
    table, cell, inv_allow, replay = stretch.table, stretch.cell, stretch.inv_allow, stretch.replay
    l = cell.l
    with dr.suspend_grad():                              # what the primal computed, detached
        a_d = cell.cubic()
        interval_d = table.interval(i)
        x0_d, v0_d, m_d = interval_d
        tau_d = l * linear_extinction_depth(a_d, x0_d, v0_d[3], m_d[3], ua, ub)
        panels, met = piece_panels(Piece(a_d, ua, ub, l, interval_d), tau_d, dr.exp(-tau_d), inv_allow, active, reach)
    T_in = acc.T                                         # in front of the piece, within the step
    width = (ub - ua) / real(dr.maximum(panels, 1))
    g = real(0.0)
    tangent = mi.Spectrum(acc.tangent)
    j = mi.UInt32(0)
    while dr.hint(j < panels, label="dvr: split panels (adjoint)"):
        interval = table.interval(i)
        gj = panel_sum(cell.cubic(), ua, width, dr.fma(real(j), width, ua), l, interval)
        g += dr.detach(gj)
        _, _, slopes = interval
        tangent = contribute(replay, replay.from_eye([T_in * dr.detach(slopes[c]) * gj for c in range(3)]),
                             active, tangent)
        j += 1
    a = cell.cubic()
    interval = table.interval(i)
    x0, v0, m = interval
    tau = l * linear_extinction_depth(a, x0, v0[3], m[3], ua, ub)
    T_end = dr.exp(-tau)
    ends = emission_ends(Piece(a, ua, ub, l, interval), T_end)
    C = [dr.fma(m[c], g, ends[c]) for c in range(3)]
    C_d = [dr.detach(c) for c in C]
    emitted = replay.from_eye([dr.fma(T_in, C_d[c], acc.C[c]) for c in range(3)])
    seen = replay.from_eye([T_in * c for c in C])
    tangent = contribute(replay, replay.part(seen, emitted, tau), active, tangent)
    return acc.then(dr.detach(tau), C_d, met, tangent, dr.detach(T_end))


@dataclass
class PieceWalk:
    """Where one cell stretch stands in its pieces (Dr.Jit loop state; :func:`integrate_cell`):
    the next piece's start u, the end ``stop`` of its monotone section (a turning point of the
    cubic, or 1), the data s at u and f1 at stop, the turning points e0 <= e1, whether the
    stretch is one piece (``one``: no control point strictly inside its corner range) and the
    pieces taken."""
    u: object
    stop: object
    s: object
    f1: object
    e0: object
    e1: object
    one: mi.Bool
    pieces: mi.UInt32

    @staticmethod
    def start(table, a, reach=None) -> "PieceWalk":
        """At the stretch's start (``reach``: its corner range, or None; see
        :func:`integrate_cell`)."""
        e0, e1 = turning_points(a, real(1.0))
        one = mi.Bool(False)
        if reach is not None:
            one = ~table.knot_between(reach[0], reach[1])
            e0, e1 = dr.select(one, 1.0, e0), dr.select(one, 1.0, e1)
        u, stop = real(0.0), real(e0)
        return PieceWalk(u, stop, cubic(a, u), cubic(a, stop), e0, e1, one, mi.UInt32(0))

    def piece(self, table, a, reach=None):
        """(ub, span, passes, x): the next piece ends at ub, where it crosses the knot x if it
        ``passes`` one, else at its section's end; ``span``: its data range (the cell's corner
        range where the stretch is one piece, else its ends: it is monotone)."""
        rising = self.f1 >= self.s
        x = table.next_knot(self.s, rising, self.f1)
        passes = dr.select(rising, x < self.f1, x > self.f1)
        ub = dr.maximum(dr.select(passes, crossing(a, self.u, self.stop, x, CROSSING_HALVINGS), self.stop), self.u)
        whole = reach if reach is not None else (self.s, self.f1)
        span = (dr.select(self.one, whole[0], self.s), dr.select(self.one, whole[1], dr.select(passes, x, self.f1)))
        return ub, span, passes, x

    def past(self, a, ub, passes, x) -> "PieceWalk":
        """On past the piece that ends at ub: past its crossing, or into the next section."""
        stop = dr.select(passes, self.stop, dr.select(self.stop < self.e1, self.e1, 1.0))
        f1 = dr.select(passes, self.f1, cubic(a, stop))
        return PieceWalk(ub, stop, dr.select(passes, x, self.f1), f1, self.e0, self.e1, self.one, self.pieces + 1)

    def done(self, table):
        """Whether the stretch is done (each knot is crossed at most once per section)."""
        return (self.u >= 1.0) | (self.pieces > 3 * table.count + 3)


@dr.syntax
def integrate_cell(stretch: Stretch, acc: StepSum, active, reach=None) -> StepSum:
    """``acc`` followed by a ``stretch`` inside one cell, the data along it the cubic ``a``
    (detached) in u = t / l in [0, 1], piece by piece in one loop (:class:`PieceWalk`): the
    stretch's monotone sections (between the cubic's turning points) are cut where they cross a
    control point, in the order they cross them (each knot at most once per section: the next
    one is sought past the last one crossed, so the loop ends). ``reach``: (lo, hi), the cell's
    corner range (the trilinear field stays within it); where no control point lies strictly
    inside it the stretch is one piece, whatever the cubic does."""
    table, a = stretch.table, stretch.a
    walk = PieceWalk.start(table, a, reach)
    active = mi.Bool(active)
    while dr.hint(active, label="dvr: split pieces"):
        ub, span, passes, x = walk.piece(table, a, reach)
        acc = integrate_piece(stretch, walk.u, ub, acc, active, span)
        walk = walk.past(a, ub, passes, x)
        active &= ~walk.done(table)
    return acc
