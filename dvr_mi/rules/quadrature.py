"""Quadrature rules of the ``dvr`` integrator: where the steps of a ray segment go, and what one
step contributes (its effective extinction and colour).

A rule splits a :class:`Segment` (the stretch [a, b] of a ray inside one medium, marched with
the step dx and the ray's jitter u) into n steps. For step k it gives (:meth:`step`) a
:class:`Step`: the position t_k where the step is shaded, its length h_k (steps tile the segment
exactly: sum h_k = b - a) and the interval [t_lo, t_hi] that must be empty for the step to be
skipped; :meth:`optics` gives the step's extinction sigma_k and colour c_k, composited as
alpha_k = 1 - exp(-sigma_k h_k) with colour c_k (:mod:`dvr_mi.rules.compositing`); :meth:`depth` the
optical depth sigma_k h_k alone (shadow rays). The marches (:mod:`dvr_mi.render.marches`) call only
these, with a rule-specific ``carry`` (what one step hands the next), so they do not change
shape per rule.

* :class:`RiemannRule`: the classical Riemann sum, one sample per step.
* :class:`PreintegratedRule`: steps between consecutive data samples, each integrated exactly
  for data linear between its two samples (:mod:`dvr_mi.rules.preintegration`): one new sample per step,
  a 2-D table lookup for full steps, the exact integral for the clipped first and last steps.
* :class:`AdaptiveRule`: the pre-integrated step, refined by halving until an embedded estimate
  of its error (one step against two half steps) meets a tolerance.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .compositing import Replay, alpha_from_optical_depth, largest
from ..core.constants import SHADOW_DEPTH
from .splitting import NodeShading

#: A carry that holds no sample (never equal to a step index).
NO_SAMPLE = 0xFFFFFFFF


@dataclass
class Segment:
    """The stretch of a ray that one march covers: [a, b] along ``ray`` inside medium ``idx``,
    with the step dx and the ray's jitter u (Dr.Jit traverses it as loop state)."""
    ray: mi.Ray3f
    idx: mi.UInt32
    a: mi.Float
    b: mi.Float
    dx: mi.Float
    u: mi.Float

    def at(self, t):
        """The world point at ray parameter t."""
        return self.ray(t)


@dataclass
class Seen:
    """What a front-to-back march has seen when it reaches a step: the radiance L so far, the
    transmittance T in front of the step, and ``level``, the ray's radiance from a pilot pass
    (None without one). The adaptive and split rules' error budgets are relative to it. In an
    adjoint pass also ``rest`` (the radiance still to come from the step on, peeled), ``adjoint``
    ((mode, δL)). ``depth_left``: the optical depth after which the
    march stops (early ray termination; None: never), for a rule that can stop inside a step;
    ``shade``: the render's shading mode, for a rule that shades at its own nodes."""
    L: mi.Spectrum
    T: mi.Float
    level: object = None
    rest: object = None
    adjoint: object = None
    depth_left: object = None
    shade: object = None


@dataclass
class Step:
    """Step k of a segment: shaded at t, of length h, skipped only where [lo, hi] is empty."""
    k: mi.UInt32
    t: mi.Float
    h: mi.Float
    lo: mi.Float
    hi: mi.Float


def step_optics(tau, C, h, alpha):
    """(sigma, colour) that composite like a step of length h with optical depth tau and emission
    C (seen from its front): sigma = tau / h, colour = C / alpha (0 where h or alpha is 0), for
    the rules that integrate a step whole.

    Worked numbers: tau = ln 2 over h = 0.5 with C = 0.25 gives sigma = 1.386 and, with
    alpha = 0.5, colour 0.5."""
    colour = dr.select(alpha > 0.0, C / dr.select(alpha > 0.0, alpha, 1.0), 0.0)
    return dr.select(h > 0.0, tau / dr.select(h > 0.0, h, 1.0), 0.0), colour


class RiemannRule:
    """The classical Riemann sum: steps of length dx from a, the last one clipped to b, each sampled
    at its front end plus ``u`` times its length.

    ``u = 0`` is the classical deterministic left-endpoint sum (first order in dx). With ``u``
    uniform in [0, 1) per ray (jitter), each sample is uniform within its step, so sum sigma(t_k) h_k
    is an unbiased estimate of the optical depth of the segment.

    Worked numbers: a = 0, b = 1, dx = 0.4, u = 0.5 gives n = 3 steps, samples at t = 0.2, 0.6, 0.9
    and lengths h = 0.4, 0.4, 0.2.
    """

    name = "riemann"
    differentiable = True
    partition_exact = False       # a brick marches its own samples of the global step grid
    pilot = None       # a rule whose pass must run first (the adaptive rule's error budget)
    default_step_factor = 1.0      # of the media's default step (half a voxel)
    whole_segments = False         # a segment is one step (:meth:`configure`)
    node_shading = False           # the rule shades its own quadrature nodes (:meth:`configure`)

    def __init__(self, tolerance=None):
        self.tolerance = tolerance

    def configure(self, shading, gradient_opacity):
        """Fit the rule to the integrator's ``shading`` mode and whether ``gradient_opacity``
        scales the extinction (nothing: every rule but ``split`` shades a step at a point)."""

    def prepare(self, media, dx):
        """What the rule needs built before tracing (nothing)."""

    def num_steps(self, seg: Segment, max_steps):
        """Number of steps of the segment (0 where it is empty), at most ``max_steps``."""
        n = dr.ceil(dr.maximum(seg.b - seg.a, 0.0) / seg.dx)
        return mi.UInt32(dr.minimum(n, float(max_steps)))

    def step(self, seg: Segment, k) -> Step:
        """Step k: sampled at its front end plus u times its length; skipped where the sample
        itself is empty."""
        front = dr.fma(mi.Float(k), seg.dx, seg.a)
        h = dr.clip(seg.b - front, 0.0, seg.dx)
        t = dr.fma(seg.u, h, front)
        return Step(k, t, h, t, t)

    def index_past(self, seg: Segment, t):
        """The first step whose sample lies at or past t (a float index, possibly negative), as
        if no step were clipped (the last one is: :meth:`first_at_or_past`)."""
        return dr.ceil((t - seg.a) / seg.dx - seg.u)

    def marker(self, seg: Segment, k):
        """Where step k sits for :meth:`index_past`: its sample."""
        return self.step(seg, k).t

    def first_at_or_past(self, seg: Segment, t, n):
        """The first of the ``n`` steps of [a, b] whose :meth:`marker` lies at or past t (0..n):
        :meth:`index_past`, corrected for the last step, which is clipped to b and so sits
        before where the unclipped grid puts it (with jitter u, its sample is at
        front + u (b - front), not front + u dx). Bricks own their samples by this index.

        Worked numbers: a = 0, b = 2.5, dx = 1, u = 0.8: samples at 0.8, 1.8, 2.4; the first at or
        past t = 2.45 is step 3 (none), where the unclipped grid (2.8) would say step 2."""
        k = mi.UInt32(dr.clip(self.index_past(seg, t), 0.0, mi.Float(n)))
        last = dr.maximum(n, 1) - 1
        return dr.select((n > 0) & (k == last) & (self.marker(seg, last) < t), n, k)

    def first_owned(self, seg: Segment, t, n):
        """The first of the ``n`` steps that a brick whose owned stretch of the ray starts at t
        owns: the first whose sample lies at or past t (:meth:`first_at_or_past`; a sample on a
        face belongs to the far brick). A brick owns the steps from this index at its entry to
        this index at its exit."""
        return self.first_at_or_past(seg, t, n)

    def start(self, media):
        """The carry before the first step (nothing)."""
        return mi.UInt32(NO_SAMPLE)

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None):
        """(sigma_k, c_k, carry, tangent) of the step: the medium at its sample. ``forward``: the
        march runs front to back; ``seen``: the :class:`Seen` state of a front-to-back march (the
        adaptive rule's tolerance is relative to the radiance). ``tangent``: in an adjoint pass of
        a rule that propagates the step's own contributions, their forward-mode image (None: the
        march propagates the step)."""
        sigma, c = media.eval(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)
        return sigma, c, carry, None

    def depth(self, media, seg: Segment, step: Step, carry, active):
        """(optical depth of the step, carry): sigma(t_k) h_k."""
        sigma, _ = media.eval(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)
        return sigma * step.h, carry


class PreintegratedRule(RiemannRule):
    """Pre-integrated classification: step k runs between consecutive samples of the data,
    at boundaries x_0 = a, x_j = min(b, a + (j - u) dx) (j >= 1; with jitter the first step is
    u' = 1 - u of a step long), and is integrated exactly for data linear between its two
    samples, with the attenuation inside it kept (:mod:`dvr_mi.rules.preintegration`). Each step
    samples the data once (the back sample is the next step's front); full steps read the
    medium's 2-D table at dx, the clipped first and last steps are integrated exactly at render
    time. The step is shaded at its midpoint, with the segment's colour. Its adjoint (shading
    ``emission``) replays each step's exact integral panel by panel, attached to the data, the
    transfer function's values and the scale (:func:`dvr_mi.rules.preintegration.segment_replay`): the
    gradient of the exact integral, of which the table's full steps are the bilinear
    interpolation.

    Worked numbers: a = 0, b = 1, dx = 0.4, u = 0 gives n = 3 steps [0, 0.4], [0.4, 0.8],
    [0.8, 1] (the last clipped, integrated exactly); u = 0.5 gives [0, 0.2], [0.2, 0.6], [0.6, 1].
    """

    name = "preintegrated"
    differentiable = True

    def prepare(self, media, dx):
        for adapter in media.adapters:                 # each medium's tables for the step dx
            adapter.prepare_preintegration(dx)

    def num_steps(self, seg: Segment, max_steps):
        n = dr.select(seg.b > seg.a, dr.ceil(dr.maximum(seg.b - seg.a, 0.0) / seg.dx + seg.u), 0.0)
        return mi.UInt32(dr.minimum(n, float(max_steps)))

    def boundary(self, seg: Segment, j):
        """Position of boundary j (step k runs from boundary k to k + 1)."""
        x = dr.fma(mi.Float(j) - seg.u, seg.dx, seg.a)
        return dr.select(j == 0, seg.a, dr.minimum(seg.b, x))

    def step(self, seg: Segment, k) -> Step:
        lo = self.boundary(seg, k)
        hi = self.boundary(seg, k + 1)
        return Step(k, 0.5 * (lo + hi), hi - lo, lo, hi)

    def index_past(self, seg: Segment, t):
        """The first step whose back boundary lies at or past t."""
        return dr.ceil((t - seg.a) / seg.dx + seg.u - 1.0)

    def marker(self, seg: Segment, k):
        """Where step k sits for :meth:`index_past`: its back boundary."""
        return self.boundary(seg, k + 1)

    def first_owned(self, seg: Segment, t, n):
        """The first of the ``n`` steps whose back boundary lies strictly past t: a step belongs
        to the brick that holds its back end, and one that ends on a face lies wholly in the near
        brick (its front sample, up to a step before the far brick's face, is read from the ghost
        voxels).

        Worked numbers: a = 0, b = 1, dx = 0.4, u = 0 (boundaries 0, 0.4, 0.8, 1): t = 0.4 gives
        step 1, t = 1 gives 3 (none), t = 0.1 gives 0."""
        k = mi.UInt32(dr.clip(dr.floor((t - seg.a) / seg.dx + seg.u - 1.0) + 1.0, 0.0, mi.Float(n)))
        # a step whose back boundary is not past t (the clipped last one, or round-off) is not owned
        k = dr.select((k < n) & (self.marker(seg, dr.minimum(k, dr.maximum(n, 1) - 1)) <= t), k + 1, k)
        return dr.minimum(k, n)

    @dr.syntax
    def samples(self, media, seg: Segment, k, carry, active, forward):
        """(front, back, carry): the data samples at both ends of step k, one taken from the
        carry where the previous step (forward: step k - 1; backward: k + 1) shared it."""
        j, stored = carry
        front, back = stored, stored
        lo, hi = self.boundary(seg, k), self.boundary(seg, k + 1)
        if active & (j != k):
            front = media.field(seg.idx, seg.at(lo), seg.ray.wavelengths, active & (j != k))
        if active & (j != k + 1):
            back = media.field(seg.idx, seg.at(hi), seg.ray.wavelengths, active & (j != k + 1))
        return front, back, (k + 1, back) if forward else (k, front)

    def start(self, media):
        return (mi.UInt32(NO_SAMPLE), media.no_field())

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None):
        replaying = seen is not None and seen.adjoint is not None
        with dr.suspend_grad(when=replaying):          # a replay returns the primal's values
            front, back, carry = self.samples(media, seg, step.k, carry, active, forward)
            h, full, wavelengths = step.h, step.h >= seg.dx, seg.ray.wavelengths
            sigma, c = media.each_medium(seg.idx, active, lambda ad, m: ad.segment(front, back, h, full, wavelengths, m),
                                         (mi.Spectrum(0.0), mi.Spectrum(0.0)))
        tangent = None
        if replaying:
            # the step's panels propagate their own contributions
            # (:func:`dvr_mi.rules.preintegration.segment_replay`), a forward-mode tangent returned
            mode, δL = seen.adjoint
            replay = Replay(mode, δL, seen.T, seen.rest, mi.Float)
            p_front, p_back, h, wavelengths = seg.at(step.lo), seg.at(step.hi), step.h, seg.ray.wavelengths
            tangent = media.each_medium(seg.idx, active, lambda ad, m: (
                ad.segment_replay(p_front, p_back, front, back, h, wavelengths, replay, m),), (mi.Spectrum(0.0),))[0]
        return sigma, c, carry, tangent

    def depth(self, media, seg: Segment, step: Step, carry, active):
        front, back, carry = self.samples(media, seg, step.k, carry, active, True)
        h = step.h
        depth = media.each_medium(seg.idx, active, lambda ad, m: (ad.segment_depth(front, back, h, m),),
                                  (mi.Spectrum(0.0),))[0]
        return depth, carry


class AdaptiveRule(PreintegratedRule):
    """Error-controlled quadrature: each step of the pre-integrated rule (dx the largest step) is
    integrated on sub-steps that end at the grid's kinks at the latest (the planes through voxel
    centres: between them the trilinear field along the ray is a cubic), chosen by an embedded
    estimate: a sub-step of length l is integrated once whole and once as two halves (each
    exactly, for data linear along it: the knot crossings of the transfer function are exact),
    and accepted when the two differ by

        T max |C_l - C_l/2| + L_behind max |tau_l - tau_l/2| <= tolerance * max(L, 1e-3) * l / D

    and no transfer-function control point lies within the data's possible bend beyond the
    three samples (twice the midpoint's distance from the chord: a feature that no sample sees
    is not left out). T is the transmittance in front of the sub-step, L the ray's radiance from
    a pilot pass (pre-integrated, at the step dx, background included), L_behind = L minus the
    radiance seen so far (what an optical-depth error attenuates), D the length of the ray's
    segment in the medium, so the accepted errors add up to about the tolerance along the ray.
    The accepted value is the two halves'; a rejected sub-step is halved (its midpoint sample
    becomes the new end), an accepted one lets the next one double, up to the step's end.
    Shadow rays use the pre-integrated depth of the whole step.

    The sub-steps re-sample the data (the ``field`` of :class:`dvr_mi.media.scene_media.SceneMedia`), so a
    step costs two samples and three exact segment integrals when its first try is accepted."""

    name = "adaptive"
    differentiable = False
    #: Its step (the largest sub-step) defaults to a quarter voxel: with half a voxel, the
    #: embedded estimate was fooled on some rays of a sharp transfer function (measured 27 x
    #: the tolerance at 1e-4; 1.8 x at a quarter voxel).
    default_step_factor = 0.5
    #: Halvings of a step, at most.
    MAX_DEPTH = 12
    #: Sub-steps tried per step, at most.
    MAX_TRIES = 512

    def __init__(self, tolerance=1e-3):
        super().__init__(tolerance)
        self.pilot = PreintegratedRule()

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None):
        front, back, carry = self.samples(media, seg, step.k, carry, active, forward)
        if seen is None or seen.level is None:
            seen = Seen(mi.Spectrum(0.0), mi.Float(1.0), mi.Float(1e-3))
        tau, C = self.refine(media, seg, step, front, back, seen, active)
        h = step.h
        sigma, colour = step_optics(tau, C, h, 1.0 - dr.exp(-tau))
        return sigma, colour, carry, None

    @dr.syntax
    def refine(self, media, seg: Segment, step: Step, front, back, seen: Seen, active):
        """(tau, C) of the step from accepted sub-steps (see the class docstring), from its
        front to its back sample."""
        # (a medium of per-channel extinction has a transmittance per channel: the largest weighs)
        idx, ray, h, T_seen = seg.idx, seg.ray, step.h, largest(seen.T)
        # the radiance still to come from behind a sub-step, as seen at the eye (weights its
        # optical-depth error), and the error the whole ray may have
        behind = dr.maximum(seen.level - dr.max(seen.L), 0.0)
        lo = self.boundary(seg, step.k)
        budget = self.tolerance * dr.maximum(seen.level, 1e-3) / dr.maximum(seg.b - seg.a, 1e-30)
        tau, C = mi.Spectrum(0.0), mi.Spectrum(0.0)
        t0, l = mi.Float(0.0), mi.Float(h)
        s0, s1 = front, back
        fresh = mi.Bool(True)          # s1 holds the sample at t0 + l
        tries = mi.UInt32(0)
        active = mi.Bool(active) & (h > 0.0)
        while dr.hint(active, label="dvr: adaptive sub-steps"):
            # a sub-step ends at the next kink of the trilinear field at the latest (a cubic within)
            t_here = lo + t0
            kink = media.each_medium(idx, active, lambda ad, m: (ad.next_kink(ray, t_here),), (mi.Float(dr.inf),))[0] - lo
            end = dr.minimum(dr.minimum(t0 + l, h), dr.maximum(kink, t0 + 1e-6 * h))
            whole = end >= h * (1.0 - 1e-6)
            end = dr.select(whole, h, end)
            stale = ~fresh | (end != t0 + l)
            if active & stale & ~whole:
                s1 = media.field(idx, ray(lo + end), ray.wavelengths, active & stale & ~whole)
            if active & stale & whole:
                s1 = back
            l = end - t0
            s_mid = media.field(idx, ray(lo + t0 + 0.5 * l), ray.wavelengths, active)
            T = T_seen * dr.exp(-dr.min(tau))
            tau_f, C_f, good = self.embedded(media, idx, s0, s_mid, s1, l, T, behind, budget, active)
            accept = good | (l <= h * (0.5 ** self.MAX_DEPTH)) | (tries >= self.MAX_TRIES)
            tries += 1
            if accept:
                C += dr.exp(-tau) * C_f
                tau += tau_f
                t0 = end
                s0 = s1
                l = 2.0 * l
                fresh = mi.Bool(False)
                active &= ~whole
            else:
                s1 = s_mid
                l = 0.5 * l
                fresh = mi.Bool(True)
        return tau, C

    @staticmethod
    def embedded(media, idx, s0, s_mid, s1, l, T, behind, budget, active):
        """(tau, C, good) of a sub-step of length l from its two halves (each exact for data
        linear along it), and whether they meet the budget against the whole sub-step: the
        embedded error estimate, weighted by the transmittance T in front and the radiance
        ``behind``, and no feature hidden between the three samples."""
        def exact(front, back, h):                     # each lane's medium, exactly
            return media.each_medium(idx, active, lambda ad, m: ad.segment_exact(front, back, h, m),
                                     (mi.Spectrum(0.0), mi.Spectrum(0.0)))
        tau_c, C_c = exact(s0, s1, l)
        tau_a, C_a = exact(s0, s_mid, 0.5 * l)
        tau_b, C_b = exact(s_mid, s1, 0.5 * l)
        tau_f, C_f = tau_a + tau_b, C_a + dr.exp(-tau_a) * C_b
        err = T * dr.max(dr.abs(C_c - C_f)) + behind * dr.max(dr.abs(tau_c - tau_f))
        hidden = media.each_medium(idx, active, lambda ad, m: (ad.hides_features(s0, s_mid, s1, m),),
                                   (mi.Bool(False),))[0]
        # float32 rounding of the sub-step's own values: no finer step can resolve less
        noise = 1e-6 * (T * dr.max(C_f) + behind * dr.max(tau_f))
        return tau_f, C_f, (err <= dr.maximum(budget * l, noise)) & ~hidden


class SplitRule(PreintegratedRule):
    """Analytic ray splitting (:mod:`dvr_mi.rules.splitting`): each step integrated over every trilinear
    cell it crosses, the cell's stretch split where the data's cubic turns and where it crosses a
    control point of the transfer function; the optical depth of each piece exact, its emission
    by parts, Gauss-Legendre on as many panels as its error bound needs (float64). ``tfmedium``
    and ``heterogeneous`` media, RGB and monochromatic variants; its adjoint replays each piece
    (shading ``emission``).

    With shading ``phong`` the lighting, and with gradient opacity its factor, are applied at the
    quadrature nodes (``node_shading``; :func:`dvr_mi.rules.splitting.shaded_emission`,
    :func:`dvr_mi.rules.splitting.modulated_piece`: estimates, not bounds). With shading ``emission``
    or ``phong`` nothing is shaded at a point of a step (``whole_segments``): a segment is one
    step, walked whole (the walk skips empty macrocells and stops where the ray is opaque, cell
    by cell). With ``single_scatter``, steps of dx from the segment's entry (no jitter: nothing
    is sampled at a point of the step), each shaded at its midpoint.

    Worked numbers: a = 0, b = 1, dx = 0.4 gives steps [0, 0.4], [0.4, 0.8], [0.8, 1] whatever
    the jitter; with ``whole_segments``, one step [0, 1]."""

    name = "split"
    differentiable = True
    default_step_factor = 2.0          # one voxel: a step spans a cell or two
    partition_exact = True             # a brick integrates its own part of each segment

    def configure(self, shading, gradient_opacity):
        self.whole_segments = shading in ("emission", "phong")
        self.node_shading = self.whole_segments and (shading == "phong" or gradient_opacity)

    def prepare(self, media, dx):
        for adapter in media.adapters:                 # what the rule reads of each medium
            adapter.prepare_split()

    @staticmethod
    def _unjittered(seg: Segment) -> Segment:
        return Segment(seg.ray, seg.idx, seg.a, seg.b, seg.dx, mi.Float(0.0))

    def num_steps(self, seg: Segment, max_steps):
        if self.whole_segments:
            return dr.select(seg.b > seg.a, mi.UInt32(1), mi.UInt32(0))
        return super().num_steps(self._unjittered(seg), max_steps)

    def boundary(self, seg: Segment, j):
        if self.whole_segments:
            return dr.select(j == 0, seg.a, seg.b)
        return super().boundary(self._unjittered(seg), j)

    def index_past(self, seg: Segment, t):
        if self.whole_segments:
            return dr.select(seg.b >= t, 0.0, 1.0)
        return super().index_past(self._unjittered(seg), t)

    def start(self, media):
        return mi.UInt32(NO_SAMPLE)

    @staticmethod
    def ends(seg: Segment, step: Step):
        """(the step starts the segment, the step ends it)."""
        return step.lo == seg.a, step.hi == seg.b

    def allowance(self, seen):
        """Per channel (r, g, b) the error the step may make per unit of transmittance share:
        tolerance x max(L so far, 1e-3) (L so far never exceeds the final L;
        :func:`dvr_mi.rules.splitting.piece_room` shares it out), then the tolerance itself (the
        relative error of an optical depth that is not exact: gradient opacity)."""
        L = seen.L if seen is not None else mi.Spectrum(0.0)
        return [self.tolerance * dr.maximum(L[min(c, len(L) - 1)], 1e-3) for c in range(3)] + \
            [mi.Float(self.tolerance)]

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None):
        replay = None
        if seen is not None and seen.adjoint is not None:
            # the pieces propagate their own contributions (:func:`dvr_mi.rules.splitting.replay_piece`)
            # and return detached values, a forward-mode tangent returned
            mode, δL = seen.adjoint
            replay = Replay(mode, δL, seen.T, seen.rest)
        tau, C, tangent = self.split(media, seg, step, self.allowance(seen), active, replay,
                                     None if seen is None else seen.depth_left, self.shading_at_nodes(seg, seen))
        # the opacity the compositing applies to this colour (its series for small depths), so
        # that alpha times the colour is C again
        sigma, colour = step_optics(tau, C, step.h, alpha_from_optical_depth(tau))
        return sigma, colour, carry, tangent if replay is not None else None

    def shading_at_nodes(self, seg: Segment, seen):
        """The shading at the quadrature nodes along the segment's ray
        (:class:`dvr_mi.rules.splitting.NodeShading`), where the rule shades its nodes; else None."""
        if not self.node_shading or seen is None or seen.shade is None:
            return None
        shade, ray = seen.shade, seg.ray
        return NodeShading(lambda p, active: shade.node_factors(seg.idx, p, -ray.d, ray.wavelengths, active),
                           shade.lit, shade.modulate, ray)

    def depth(self, media, seg: Segment, step: Step, carry, active):
        tau, _, _ = self.split(media, seg, step, None, active, None, SHADOW_DEPTH, None)
        return tau, carry

    def split(self, media, seg: Segment, step: Step, allow, active, replay, depth_left, shading):
        """(tau, C, tangent) of each lane's stretch of the step in its medium, split with each
        piece's error bounded (:meth:`dvr_mi.media.adapters.TFAdapter.split`)."""
        ray, lo, hi, ends = seg.ray, step.lo, step.hi, self.ends(seg, step)
        return media.each_medium(seg.idx, active, lambda ad, m: ad.split(ray, lo, hi, ends, allow, m, replay, depth_left,
                                                                         shading),
                                 (mi.Spectrum(0.0), mi.Spectrum(0.0), mi.Spectrum(0.0)))


#: Quadrature rules by the ``quadrature`` parameter of the ``dvr`` integrator.
RULES = {"riemann": RiemannRule, "preintegrated": PreintegratedRule, "adaptive": AdaptiveRule, "split": SplitRule}
