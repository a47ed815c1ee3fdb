"""Pre-integrated classification: the emission-absorption integral of a segment over which the
data value varies linearly, with the attenuation inside the segment kept (Engel, Kraus & Ertl
2001; the shortcut that drops it is first order and loses to the Riemann sum, Etiene et al. 2013).

Along a segment of length h whose data value runs linearly from s_f (front) to s_b (back), a
piecewise-linear transfer function makes the extinction sigma and the colour c piecewise linear
in the distance t, with a break wherever s crosses a control point. On each knot-free piece
(sigma0 -> sigma1, c0 -> c1 over a length l) the optical depth is exact,

    tau = l (sigma0 + sigma1) / 2,

and the emission seen from the piece's front, C = int_0^l c(t) sigma(t) exp(-int_0^t sigma) dt,
is integrated by 4-point Gauss-Legendre on panels of optical depth <= 1/2, whose exponent
int_0^t sigma is exact (a quadratic): relative error below 3e-7 (tests/test_preintegration.py,
against float64 Simpson sums on the knot-free pieces). Pieces and panels are composited front to back.

Three users, one integral (:func:`segment_integral`):

* the 2-D table over (s_f, s_b) at the integrator's step (:class:`PreintegrationTable`, Dr.Jit, float64, one
  lane per entry), which the ``preintegrated`` rule reads for every full step;
* the steps of any other length (a medium segment's clipped first and last steps, the sub-steps
  of the ``adaptive`` rule), integrated exactly at render time, in float32;
* Mitsuba's own media, whose sigma and albedo are the data (a profile of two knots per lane).

The optical depth of a linear segment needs only the prefix integral of sigma (:class:`DepthTable`): exact, and one lookup per end, for shadow rays too.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import drjit as dr
import mitsuba as mi

from ..compositing import contribute
from ...core.constants import LUMINANCE, KernelConstants, owned_floats
from fractions import Fraction
import time

#: 4-point Gauss-Legendre nodes and weights on [0, 1].
GL_NODES = (0.0694318442029737, 0.3300094782075719, 0.6699905217924281, 0.9305681557970263)
GL_WEIGHTS = (0.1739274225687269, 0.3260725774312731, 0.3260725774312731, 0.1739274225687269)

#: A segment's integration stops at this optical depth (transmittance 2e-9): nothing behind
#: it is visible in float32.
DEPTH_CUTOFF = 20.0

#: Largest optical depth of one Gauss-Legendre panel.
PANEL_DEPTH = 0.5

#: Entries of the 2-D table per axis: at least, at most.
TABLE_MIN, TABLE_MAX = 513, 1025


def panel_fraction(l, s0, s1):
    """Fraction f of a piece of length l (extinction s0 -> s1, linear) whose optical depth is
    PANEL_DEPTH: the root of l (s0 f + (s1 - s0) f^2 / 2) = PANEL_DEPTH, cancellation-free.

    Worked numbers (PANEL_DEPTH = 1/2): l = 1, s0 = s1 = 4 gives f = 0.125; s0 = 0, s1 = 8
    gives f = 0.354 (8 f^2 / 2 = 1/2)."""
    a = l * s0
    return 2.0 * PANEL_DEPTH / (a + dr.sqrt(dr.maximum(a * a + 2.0 * PANEL_DEPTH * l * (s1 - s0), 0.0)))


def panel(l, s0, s1, c0, c1):
    """(tau, C) of a panel of length l with sigma and every colour channel linear in t (sigma
    s0 -> s1, a list of sigma channels, one or one per colour; c0, c1 lists of colour
    channels): tau exact, C by 4-point Gauss-Legendre with the exact exponent.

    Worked numbers: l = 1, sigma = 1, c = 1 (constant) gives tau = 1 and C = 1 - e^-1 = 0.63212
    (the quadrature agrees to 1e-12; a piece whose sigma falls from 3 to 0.5 to 6e-8)."""
    tau = [0.5 * l * (a + b) for a, b in zip(s0, s1)]
    C = [0.0] * len(c0)
    for f, w in zip(GL_NODES, GL_WEIGHTS):
        s = [dr.lerp(a, b, f) for a, b in zip(s0, s1)]
        attenuation = [dr.exp(-l * f * (a + 0.5 * f * (b - a))) for a, b in zip(s0, s1)]
        for ch in range(len(c0)):
            k = ch if len(s) > 1 else 0
            C[ch] = C[ch] + (w * l) * dr.lerp(c0[ch], c1[ch], f) * s[k] * attenuation[k]
    return tau, C


class KnotProfile:
    """A piecewise-linear function of the data value: knots x (sorted, duplicates make a step)
    with values (colour channels, then sigma times ``scale``), constant beyond the end knots.
    Values are read by gathers from flat arrays of the profile's float type ``Float``."""

    sigmas = 1

    def __init__(self, x, values, colours, scale=1.0, Float=None):
        self.Float = Float or mi.Float
        values = np.asarray(values, np.float64)
        self.n, self.colours, self.width = len(x), colours, values.shape[1]
        self.x = self.Float(np.asarray(x, np.float64))
        self.v = self.Float(values.ravel())
        self.scale = scale
        dr.eval(self.x, self.v)

    def knot(self, p):
        """(x_p, values at knot p) for an Int32 index p in [-1, n]: x = -inf / +inf beyond the
        ends, with the end values."""
        pc = mi.UInt32(dr.clip(p, 0, self.n - 1))
        x = dr.gather(self.Float, self.x, pc)
        x = dr.select(p < 0, -dr.inf, dr.select(p >= self.n, dr.inf, x))
        v = [dr.gather(self.Float, self.v, pc * self.width + c) for c in range(self.width)]
        v[-1] = v[-1] * self.scale
        return x, v

    def start(self, xf, ascending):
        """Index p of the piece [x_p, x_p+1] a walk from xf starts in: ascending, the last knot
        with x <= xf; descending, the last with x < xf."""
        return mi.Int32(self.count_below(xf, ~ascending)) - 1

    def count_below(self, x, strict):
        """Number of knots < x (where ``strict``, a bool or a mask) or <= x, per lane (a binary
        search)."""
        def before(i):
            k = dr.gather(self.Float, self.x, i)
            return dr.select(strict, k < x, k <= x)
        return dr.binary_search(0, self.n, before)

    def hides_knots(self, lo, hi, delta):
        """Lanes where [lo - delta, hi + delta] holds a knot that [lo, hi] does not: data that
        deviate by delta from the samples could cross a feature no sample sees."""
        inner = self.count_below(hi, False) - self.count_below(lo, True)
        outer = self.count_below(hi + delta, False) - self.count_below(lo - delta, True)
        return outer > inner


class LinearEnds:
    """The profile of Mitsuba's own media along a segment: the albedo and sigma (a list of
    channels each) linear from the front sample to the back sample (knots at 0 and 1, per
    lane); integrate it from xf = 0 to xb = 1."""

    n = 2

    def __init__(self, front, back):
        self.front, self.back = front, back          # (colour channels, sigma channels)
        self.colours, self.sigmas = len(front[0]), len(front[1])

    def knot(self, p):
        x = dr.select(p < 0, -dr.inf, dr.select(p == 0, 0.0, dr.select(p == 1, 1.0, dr.inf)))
        first = p <= 0
        values = [dr.select(first, a, b) for a, b in zip(self.front[0] + self.front[1], self.back[0] + self.back[1])]
        return mi.Float(x), values

    @staticmethod
    def start(xf, ascending):
        return mi.Int32(0)


class SegmentLine(NamedTuple):
    """A segment of length ``h`` as :func:`segment_integral` walks it: the data runs linearly from
    ``xf`` by ``span`` (``flat``: span is 0) through the piecewise-linear ``profile``, its knots
    crossed in the order ``ascending`` says (``step``: +1 or -1 from one knot to the next)."""
    profile: object
    xf: object
    span: object
    flat: object
    h: object
    ascending: object
    step: object


def _values_on_piece(line: SegmentLine, knot_a, knot_c, t, replayed=False):
    """(colour channels, sigma channels) at distance t of a segment (data xf + span t / h) on
    the piece between knots ``knot_a`` = (xa, va) and ``knot_c`` = (xc, vc), clamped to the piece.

    ``replayed``: as a replay forms them, attached (:func:`segment_replay`): the piece's linear
    function neither clamped to the piece (the detached walk put t inside it, up to rounding; a
    clamp at an end that a panel shares with a knot would drop the value's derivative there) nor
    held at xf where the primal's span is 0 (``flat``: its derivative is not)."""
    profile, xf, span, flat, h = line.profile, line.xf, line.span, line.flat, line.h
    (xa, va), (xc, vc) = knot_a, knot_c
    x = dr.fma(span, t / h, xf) if replayed else dr.select(flat, xf, dr.fma(span, t / h, xf))
    width = xc - xa
    finite = dr.isfinite(width) & (width > 0)
    w = (x - xa) / dr.select(finite, width, 1.0)
    w = dr.select(finite, w if replayed else dr.clip(w, 0.0, 1.0), dr.select(dr.isinf(xa), 1.0, 0.0))
    v = [dr.lerp(a, c, w) for a, c in zip(va, vc)]
    return v[:profile.colours], v[profile.colours:]


def _composite(tau, C, d_tau, d_C):
    """tau + d_tau and C + T d_C with T = exp(-tau) per channel (one sigma channel: shared)."""
    T = [dr.exp(-x) for x in tau]
    C = [c + T[ch if len(T) > 1 else 0] * d for ch, (c, d) in enumerate(zip(C, d_C))]
    return [a + b for a, b in zip(tau, d_tau)], C


def _panel_end(line: SegmentLine, t, p):
    """Where the next panel of :func:`segment_integral` from t ends, the next knot crossing or
    optical depth PANEL_DEPTH, whichever comes first: (its end, the piece index after it, the
    panel's values (c0, s0, c1, s1): colour and sigma channels at t and at its end)."""
    xf, span, flat, h = line.xf, line.span, line.flat, line.h
    xa, va = line.profile.knot(p)
    xc, vc = line.profile.knot(p + 1)
    far = dr.select(line.ascending, xc, xa)
    t_far = dr.select(flat | dr.isinf(far), h, h * (far - xf) / dr.select(flat, 1.0, span))
    t_next = dr.clip(t_far, t, h)
    c0, s0 = _values_on_piece(line, (xa, va), (xc, vc), t)
    c1, s1 = _values_on_piece(line, (xa, va), (xc, vc), t_next)
    l = t_next - t
    # panels of optical depth <= PANEL_DEPTH (the deepest channel decides)
    cut = 0.5 * l * _maximum([a + b for a, b in zip(s0, s1)]) > PANEL_DEPTH
    f = dr.clip(dr.select(cut, _minimum([panel_fraction(l, a, b) for a, b in zip(s0, s1)]), 1.0), 0.0, 1.0)
    s1 = [dr.select(cut, dr.lerp(a, b, f), b) for a, b in zip(s0, s1)]
    c1 = [dr.select(cut, dr.lerp(a, b, f), b) for a, b in zip(c0, c1)]
    end = dr.select(cut, t + f * l, t_next)
    return end, dr.select(cut, p, p + line.step), (c0, s0, c1, s1)


def _next_panel(line: SegmentLine, t, p, tau, C):
    """One iteration of :func:`segment_integral`: the next panel (:func:`_panel_end`),
    composited onto (tau, C). Returns (t, p, tau, C) after it."""
    end, p, (c0, s0, c1, s1) = _panel_end(line, t, p)
    d_tau, d_C = panel(end - t, s0, s1, c0, c1)
    tau, C = _composite(tau, C, d_tau, d_C)
    return end, p, tau, C


def _walk_start(profile, xf, xb, h, active):
    """The state :func:`segment_integral` and :func:`segment_replay` start from: (active,
    the :class:`SegmentLine`, p, t, tau, C, iterations, cap)."""
    Float = type(xf)
    ascending = xb >= xf
    span = xb - xf
    line = SegmentLine(profile, xf, span, span == 0.0, h, ascending, dr.select(ascending, mi.Int32(1), mi.Int32(-1)))
    return (mi.Bool(active) & (h > 0), line, profile.start(xf, ascending), Float(0.0),
            [Float(0.0) for _ in range(profile.sigmas)], [Float(0.0) for _ in range(profile.colours)],
            mi.Int32(0), profile.n + 8 + 2 * int(DEPTH_CUTOFF / PANEL_DEPTH))


@dr.syntax
def segment_integral(profile, xf, xb, h, active=True):
    """(tau, C, alpha): optical depth (list of sigma channels), emission seen from the front
    (list of colour channels) and opacity 1 - exp(-tau) (first sigma channel) of a segment of
    length h over which the data value runs linearly from xf to xb, through the piecewise-linear
    ``profile`` (:class:`KnotProfile`, :class:`LinearEnds`). Exact up to the panels' quadrature
    (see the module docstring); stops at DEPTH_CUTOFF.

    Worked numbers: a grey step transfer function (sigma 0 below x = 1, 2 above, colour 1) with
    xf = 0, xb = 2, h = 1: the back half of the segment has sigma 2, so tau = 1 and
    C = e^0 (1 - e^-1) = 0.63212."""
    active, line, p, t, tau, C, it, cap = _walk_start(profile, xf, xb, h, active)
    while dr.hint(active, label="dvr: pre-integrated segment"):
        t, p, tau, C = _next_panel(line, t, p, tau, C)
        it += 1
        active &= (t < h) & (_minimum(tau) < DEPTH_CUTOFF) & (it < cap)
    return tau, C, 1.0 - dr.exp(-tau[0])


class AttachedKnots:
    """A :class:`KnotProfile`'s knots with their values read from the medium's differentiable
    parameters where a replay needs them (inside the loop body that propagates, by gathers whose
    reverse-mode scatters accumulate per thread, ``dr.ReduceMode.Expand``): the control points'
    values ``values`` (flat K x 4: r, g, b, extinction; the colour's luminance in monochromatic
    variants) and the extinction ``scale`` (one value)."""

    sigmas = 1

    def __init__(self, profile: KnotProfile, values, scale):
        self.profile, self.values, self.scale = profile, values, scale
        self.n, self.colours = profile.n, profile.colours

    def knot(self, p):
        """(x_p, values at knot p) as :meth:`KnotProfile.knot`, attached."""
        pc = mi.UInt32(dr.clip(p, 0, self.n - 1))
        x, _ = self.profile.knot(p)
        v = [dr.gather(mi.Float, self.values, pc * 4 + c, mode=dr.ReduceMode.Expand) for c in range(4)]
        scale = dr.gather(mi.Float, self.scale, dr.zeros(mi.UInt32, dr.width(pc)), mode=dr.ReduceMode.Expand)
        colour = [sum(float(LUMINANCE[c]) * v[c] for c in range(3))] if self.colours == 1 else v[:3]
        return x, colour + [v[3] * scale]


@dr.syntax
def segment_replay(profile, attached, xf, xb, h, replay, active=True):
    """The adjoint side of :func:`segment_integral` (as :func:`dvr_mi.rules.split.pieces.replay_piece` is
    of a split piece): the segment's panels walked again detached (``profile``, xf, xb: what the
    primal read), each panel's (tau, C) formed again attached to the parameters inside the loop
    body, from ``attached()`` -> (profile, xf, xb) (:class:`AttachedKnots` or a
    :class:`LinearEnds` of attached samples), at the detached panel ends (a knot crossing moves
    with the data, but the profile is continuous there, so the boundary terms of neighbouring
    panels cancel), and its contribution T (T_in C - B tau) propagated
    (:func:`dvr_mi.rules.compositing.contribute`; ``replay``: :class:`dvr_mi.rules.compositing.Replay`),
    T_in the transmittance in front of the panel within the segment, B the radiance behind it.
    Returns the segment's forward-mode image tangent (else 0)."""
    active, line, p, t, tau, C, it, cap = _walk_start(profile, xf, xb, h, active)
    tangent = mi.Spectrum(0.0)
    while dr.hint(active, label="dvr: pre-integrated segment (adjoint)"):
        with dr.suspend_grad():
            end, p_next, _ = _panel_end(line, t, p)
        knots, xf_a, xb_a = attached()
        xa, va = knots.knot(p)
        xc, vc = knots.knot(p + 1)
        attached_line = line._replace(profile=knots, xf=xf_a, span=xb_a - xf_a)
        c0, s0 = _values_on_piece(attached_line, (xa, va), (xc, vc), t, replayed=True)
        c1, s1 = _values_on_piece(attached_line, (xa, va), (xc, vc), end, replayed=True)
        d_tau, d_C = panel(end - t, s0, s1, c0, c1)
        T_in = [dr.exp(-x) for x in tau]
        k = [ch if len(tau) > 1 else 0 for ch in range(len(C))]
        C_next = [C[ch] + T_in[k[ch]] * dr.detach(d_C[ch]) for ch in range(len(C))]
        emitted = replay.at_eye(C_next)            # the segment's emission up to and with the panel
        seen = replay.at_eye([T_in[k[ch]] * d_C[ch] for ch in range(len(C))])
        Lo = replay.part(seen, emitted, [d_tau[k[ch]] for ch in range(len(C))])
        tangent = contribute(replay, Lo, active, tangent)
        tau = [tau[i] + dr.detach(d_tau[i]) for i in range(len(tau))]
        C = C_next
        t, p = end, p_next
        it += 1
        active &= (t < h) & (_minimum(tau) < DEPTH_CUTOFF) & (it < cap)
    return tangent


def _select_all(mask, xs, ys):
    """[select(mask, x, y)] channel by channel."""
    return [dr.select(mask, x, y) for x, y in zip(xs, ys)]


def _maximum(xs):
    out = xs[0]
    for x in xs[1:]:
        out = dr.maximum(out, x)
    return out


def _minimum(xs):
    out = xs[0]
    for x in xs[1:]:
        out = dr.minimum(out, x)
    return out


# -- the 2-D table --------------------------------------------------------------------------------
def table_resolution(knots, lo, hi, minimum=TABLE_MIN, maximum=TABLE_MAX):
    """Entries per axis of the (s_f, s_b) table over [lo, hi]: enough that the narrowest gap
    between distinct control points spans two cells, at least ``minimum``, at most ``maximum``;
    where the control points lie on a common grid (up to ``maximum`` - 1 cells), a multiple of
    it plus one, so that every control point is an entry.

    >>> table_resolution(np.array([0.0, 100.0, 103.0, 255.0]), 0.0, 255.0)
    766
    """
    knots = np.unique(np.asarray(knots, np.float64))
    span = max(hi - lo, 1e-30)
    gaps = np.diff(knots)
    need = 2.0 * span / gaps.min() if len(gaps) else 1.0
    cells = int(min(max(math.ceil(need), minimum - 1), maximum - 1))
    grid = 1
    for x in np.concatenate([knots, [lo, hi]]):
        q = Fraction((x - lo) / span).limit_denominator(maximum - 1)
        if abs(float(q) - (x - lo) / span) > 1e-9:
            return cells + 1
        grid = grid * q.denominator // math.gcd(grid, q.denominator)
        if grid > maximum - 1:
            return cells + 1
    multiple = grid * -(-cells // grid)
    return (multiple if multiple <= maximum - 1 else cells) + 1


class PreintegrationTable:
    """The 2-D pre-integration table of one transfer function at one step length: for data
    values s_f, s_b on an R x R grid over [lo, hi], the segment's emission C (seen from its
    front) and opacity alpha (:func:`segment_integral`, in float64), as a 4-channel texture
    (C r, g, b, alpha; grey variants C, 0, 0, alpha) read bilinearly.

    ``size``, ``nbytes`` and ``build_seconds`` say what it cost."""

    def __init__(self, profile64, lo, hi, h, size):
        start = time.perf_counter()
        R = self.size = int(size)
        self.lo, self.hi, self.h = float(lo), float(hi), float(h)
        F64 = profile64.Float
        i = dr.arange(type(dr.zeros(mi.UInt32)), R * R)
        grid = (self.hi - self.lo) / (R - 1)
        xf = F64(i % R) * grid + self.lo            # lanes: s_f fastest (texture x)
        xb = F64(i // R) * grid + self.lo
        _, C, alpha = segment_integral(profile64, xf, xb, F64(self.h))
        channels = list(C) + [F64(0.0)] * (3 - len(C)) + [alpha]
        table = dr.zeros(mi.Float, 4 * R * R)
        for c in range(4):
            dr.scatter(table, mi.Float(channels[c]), dr.arange(mi.UInt32, R * R) * 4 + c)
        dr.eval(table)
        dr.sync_thread()                   # kernels run asynchronously: time the work, not its launch
        self.texture = mi.Texture2f(mi.TensorXf(table, shape=(R, R, 4)), use_accel=False,
                                    filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        self.nbytes = 16 * R * R
        # texture coordinate of data value s: entries at texel centres (i + 0.5) / R
        k = (R - 1) / (R * (self.hi - self.lo))
        self._coeff = KernelConstants([k, 0.5 / R - self.lo * k])
        self.build_seconds = time.perf_counter() - start

    def lookup(self, sf, sb, active=True):
        """(C channels, alpha) of a full step from s_f to s_b (bilinear in the table)."""
        a, b = self._coeff[0], self._coeff[1]
        v = self.texture.eval(mi.Point2f(dr.fma(sf, a, b), dr.fma(sb, a, b)), active)
        return v[:3], v[3]


# -- optical depth from the prefix integral of sigma ---------------------------------------------
class DepthTable:
    """Exact optical depth of a linear segment through a transfer function's extinction table
    (n entries, sigma linear between them, constant beyond): tau = h * (mean of sigma over
    [s_f, s_b]). Per cell i one gather of four floats: the prefix integral P_i of sigma up to
    entry i (a float32 pair hi + lo, summed in float64, so that differences of nearby entries do
    not cancel) and sigma at both of the cell's ends; the partial cells at both ends of the
    segment are integrated in closed form (sigma is linear within a cell), the whole cells
    between them by the difference of prefix integrals.

    Worked numbers: entries 0, 1, 2 (x = 0, 1, 2) with sigma 0, 2, 0: s_f = 0, s_b = 2 give the
    mean sigma 1; s_f = s_b = 0.5 gives sigma(0.5) = 1; s_f = 0.25, s_b = 0.75 (one cell) give
    sigma(0.5) = 1."""

    def __init__(self, sigma, x0, x1, scale_param):
        sigma = np.asarray(sigma, np.float64)
        self.n = len(sigma)
        self.dx = (x1 - x0) / (self.n - 1)
        prefix = np.concatenate([[0.0], np.cumsum(0.5 * self.dx * (sigma[1:] + sigma[:-1]))])
        hi = prefix.astype(np.float32)
        lo = (prefix - hi.astype(np.float64)).astype(np.float32)
        nxt = np.concatenate([sigma[1:], sigma[-1:]])
        self.cells = owned_floats(np.stack([hi, lo, sigma, nxt], 1))      # (n, 4): P hi, P lo, sigma_i, sigma_i+1
        self.scale = scale_param
        self._c = KernelConstants([x0, 1.0 / self.dx, self.dx, self.n - 1, x1, sigma[0], sigma[-1]], mi.Float)

    def mean_sigma(self, sf, sb, active=True):
        """Mean (scaled) extinction over [min(sf, sb), max(sf, sb)]."""
        x0, inv, dx, last, x1, s_first, s_last = (self._c[i] for i in range(7))
        lo, hi = dr.minimum(sf, sb), dr.maximum(sf, sb)
        # beyond the table's ends sigma is constant
        outside = s_first * dr.maximum(dr.minimum(hi, x0) - lo, 0.0) + s_last * dr.maximum(hi - dr.maximum(lo, x1), 0.0)
        lo_in, hi_in = dr.clip(lo, x0, x1), dr.clip(hi, x0, x1)

        def cell(x):
            """(cell index, its row (P hi, P lo, sigma_i, sigma_i+1), offset into the cell)."""
            u = (x - x0) * inv
            i = mi.UInt32(dr.clip(dr.floor(u), 0.0, last))
            return i, dr.gather(mi.Array4f, self.cells, i, active), (u - mi.Float(i)) * dx
        i, a, da = cell(lo_in)
        j, b, db = cell(hi_in)

        def partial(row, t0, t1):
            """Integral of a cell's linear sigma from offset t0 to t1."""
            return (t1 - t0) * (row[2] + (row[3] - row[2]) * (t0 + t1) * (0.5 / dx))
        # whole cells strictly between i and j: P_j - P_i+1, with P_i+1 = P_i + cell i's integral
        between = dr.select(j > i + 1, ((b[0] - a[0]) + (b[1] - a[1])) - partial(a, 0.0, dx), 0.0)
        inside = dr.select(i == j, partial(a, da, db), partial(a, da, dx) + between + partial(b, 0.0, db))
        length = hi - lo
        point = dr.select(lo < x0, s_first, dr.select(lo > x1, s_last, a[2] + (a[3] - a[2]) * da * inv))
        mean = dr.select(length > 0.0, (inside + outside) / dr.select(length > 0.0, length, 1.0), point)
        # within one cell sigma is linear, so its mean is sigma at the midpoint: no quotient of two
        # differences of nearly equal values (for ends a few float32 units apart, the offsets'
        # difference and the ends' difference round apart: measured 1e-3 off)
        one_cell = (i == j) & (lo >= x0) & (hi <= x1)
        mean = dr.select(one_cell, a[2] + (a[3] - a[2]) * (0.5 * (da + db)) * inv, mean)
        return dr.maximum(mean, 0.0) * self.scale


# -- one tfmedium's segments --------------------------------------------------------------------
class TransferFunctionSegments:
    """What the ``preintegrated`` and ``adaptive`` rules need of one ``tfmedium`` at one step
    length dx: the 2-D table (over the union of the data's and the transfer function's ranges,
    so that no segment's end is clamped), the exact optical depth, and the exact integral for
    steps of any other length. Built by :func:`dvr_mi.rules.preintegrated.rule.segments_of`;
    the integrator's store keeps it until the transfer function, the scale, the data or dx
    change (:func:`dvr_mi.rules.preintegrated.rule.steps_of`)."""

    def __init__(self, medium, dx, data_range):
        values = np.array(dr.detach(medium.tf_values.array), np.float64).reshape(-1, 4)
        if mi.is_monochromatic:
            values = np.stack([values[:, :3] @ LUMINANCE, values[:, 3]], 1)
        self.colours = values.shape[1] - 1
        knots = medium.compiled.x
        x0, x1 = medium.compiled.x_range
        lo, hi = min(data_range[0], x0), max(data_range[1], x1)
        if not hi > lo:
            hi = lo + 1.0
        size = table_resolution(knots, lo, hi)
        self.table = PreintegrationTable(KnotProfile(knots, values, self.colours, medium.scale_value,
                                                     mi.Float64), lo, hi, dx, size)
        self.profile = KnotProfile(knots, values, self.colours, medium.scale_param, mi.Float)
        self.depth = DepthTable(medium.lut_sigma, x0, x1, medium.scale_param)

    def mean_sigma(self, sf, sb, active=True):
        """Exact mean extinction of a linear segment from sf to sb (:class:`DepthTable`)."""
        return self.depth.mean_sigma(sf, sb, active)

    def exact(self, sf, sb, h, active=True):
        """(tau, C channels, alpha) of a segment of any length h (:func:`segment_integral`)."""
        tau, C, alpha = segment_integral(self.profile, sf, sb, h, active)
        return tau[0], C, alpha

    @dr.syntax
    def optics(self, sf, sb, h, full, active=True):
        """(sigma, colour channels) of a step from sf to sb of length h: sigma its exact mean
        extinction, colour its emission over its opacity; from the table where ``full`` (h = dx),
        exactly elsewhere."""
        sigma = self.mean_sigma(sf, sb, active)
        C, alpha = self.table.lookup(sf, sb, active & full)
        C = list(C[:self.colours])
        if active & ~full:
            _, C_exact, alpha_exact = self.exact(sf, sb, h, active & ~full)
            C = _select_all(full, C, C_exact)
            alpha = dr.select(full, alpha, alpha_exact)
        inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
        return sigma, [c * inv for c in C]
