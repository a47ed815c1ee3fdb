"""The classical Riemann sum (:class:`RiemannRule`): one sample per step. The rule every other
rule refines (:mod:`dvr_mi.rules.quadrature`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .projection import IsoHit, Projection
from .steps import NO_SAMPLE, Segment, Step, StepOptics, StepRange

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

    def prepare(self, media, dx) -> list:
        """What the rule reads of each medium of ``media``, built before tracing for the step dx,
        one entry per medium (:meth:`dvr_mi.media.scene_media.SceneMedia.prepare_rule` keeps
        them): nothing."""
        return []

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

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None) -> StepOptics:
        """The step's :class:`dvr_mi.rules.steps.StepOptics`: the medium at its sample, with the
        field's gradient there where the media read it with the data. ``forward``: the march
        runs front to back; ``seen``: the :class:`dvr_mi.rules.steps.Seen` state of a
        front-to-back march (the adaptive rule's tolerance is relative to the radiance)."""
        sigma, c, gradient = media.eval_with_gradient(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)
        return StepOptics(sigma, c, carry, None, gradient)

    @dr.syntax
    def project(self, media, seg: Segment, acc: Projection, active, steps: StepRange) -> Projection:
        """``acc`` and the segment's data, sampled where its ``steps`` are: each sample stands
        for its step, the extremes are the samples' (the peers' projection)."""
        k, n = mi.UInt32(steps.first), mi.UInt32(steps.end)
        active = mi.Bool(active) & (k < n)
        while dr.hint(active, label="dvr: projection (samples)"):
            step = self.step(seg, k)
            s = mi.Float64(media.field(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)[0])
            t = mi.Float64(step.t)
            acc = acc.seen(s, s, s * mi.Float64(step.h), mi.Float64(step.h), active, (t, t))
            k += 1
            active &= k < n
        return acc

    @dr.syntax
    def find_iso(self, media, seg: Segment, hit: IsoHit, active, isos, steps: StepRange) -> IsoHit:
        """``hit`` or the segment's first crossing of one of the ``isos`` between two samples
        (the line through them: what the peers find), the samples where its ``steps`` are (as
        :meth:`project`'s): a crossing belongs to the step of the later sample (a brick's first
        crossing starts from the sample before its own first)."""
        first, n, skip = mi.UInt32(steps.first), mi.UInt32(steps.end), steps.skip
        k = dr.maximum(first, 1) - 1
        start = mi.UInt32(k)
        s_prev, t_prev = mi.Float64(0.0), mi.Float64(0.0)
        jumper = skip.start(seg.ray) if skip is not None else None
        active = mi.Bool(active) & (k < n) & ~hit.done()
        while dr.hint(active, label="dvr: isosurface (samples)"):
            step = self.step(seg, k)
            t = mi.Float64(step.t)
            s = mi.Float64(media.field(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)[0])
            for iso in isos:
                iso = mi.Float64(iso)
                crosses = active & (k > start) & ((s_prev - iso) * (s - iso) <= 0.0) & (s != s_prev)
                w = (iso - s_prev) / dr.select(s != s_prev, s - s_prev, 1.0)
                hit = hit.first(dr.fma(w, t - t_prev, t_prev), iso, crosses)
            s_prev, t_prev = s, t
            k_next = k + 1
            if dr.hint(jumper is not None, mode="scalar"):
                k_next, jumper = skip.next_step(self, seg, step, jumper, active)
            k = k_next
            active &= (k < n) & ~hit.done()
        return hit

    def depth(self, media, seg: Segment, step: Step, carry, active):
        """(optical depth of the step, carry): sigma(t_k) h_k."""
        sigma, _ = media.eval(seg.idx, seg.at(step.t), seg.ray.wavelengths, active)
        return sigma * step.h, carry
