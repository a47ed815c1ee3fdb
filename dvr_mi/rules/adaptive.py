"""The ``adaptive`` rule (:class:`AdaptiveRule`): the pre-integrated step refined by halving
until an embedded estimate of its error meets a tolerance; it reads what the ``preintegrated``
rule prepares of each medium (:func:`dvr_mi.rules.preintegrated.rule.steps_of`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .compositing import largest
from .preintegrated.rule import PreintegratedRule
from .steps import Seen, Segment, Step, StepOptics, step_optics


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
        return StepOptics(sigma, colour, carry)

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
            tau_f, C_f, good = self.embedded(media, idx, (s0, s_mid, s1), l, (T, behind, budget), active)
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
    def embedded(media, idx, samples, l, weights, active):
        """(tau, C, good) of a sub-step of length l from its two halves (each exact for data
        linear along it), and whether they meet the budget against the whole sub-step: the
        embedded error estimate, weighted by the transmittance T in front and the radiance
        ``behind`` (``weights``: (T, behind, budget)), and no feature hidden between the three
        ``samples`` (the front, the midpoint and the back)."""
        (s0, s_mid, s1), (T, behind, budget) = samples, weights

        def exact(front, back, h):                     # each lane's medium, exactly
            return media.each_prepared(idx, active, lambda st, m: st.segment_exact(front, back, h, m),
                                       (mi.Spectrum(0.0), mi.Spectrum(0.0)))
        tau_c, C_c = exact(s0, s1, l)
        tau_a, C_a = exact(s0, s_mid, 0.5 * l)
        tau_b, C_b = exact(s_mid, s1, 0.5 * l)
        tau_f, C_f = tau_a + tau_b, C_a + dr.exp(-tau_a) * C_b
        err = T * dr.max(dr.abs(C_c - C_f)) + behind * dr.max(dr.abs(tau_c - tau_f))
        hidden = media.each_prepared(idx, active, lambda st, m: (st.hides_features(s0, s_mid, s1, m),),
                                     (mi.Bool(False),))[0]
        # float32 rounding of the sub-step's own values: no finer step can resolve less
        noise = 1e-6 * (T * dr.max(C_f) + behind * dr.max(tau_f))
        return tau_f, C_f, (err <= dr.maximum(budget * l, noise)) & ~hidden
