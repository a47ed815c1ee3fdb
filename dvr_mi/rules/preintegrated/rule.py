"""The ``preintegrated`` rule (:class:`PreintegratedRule`): steps between consecutive data
samples, each integrated exactly for data linear between them (:mod:`dvr_mi.rules.preintegrated.tables`),
and what it prepares of each medium of the scene (:func:`steps_of`): a ``tfmedium``'s tables
(:class:`ClassifiedSteps`), or the linear steps of a Mitsuba medium, whose extinction and
albedo are the data (:class:`LinearSteps`)."""
from __future__ import annotations

from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from ..compositing import Replay
from ..riemann import RiemannRule
from ..steps import NO_SAMPLE, Segment, Step, StepOptics
from .tables import AttachedKnots, LinearEnds, TransferFunctionSegments, segment_integral, segment_replay


def steps_of(adapter, dx, store):
    """What the pre-integrated rules read of the medium of ``adapter`` at step dx: a
    ``tfmedium``'s :class:`ClassifiedSteps` (its tables kept in ``store``, a
    :class:`dvr_mi.core.stores.FrameStore`, while the transfer function, the scale, the data, dx
    and the table's range stay), else :class:`LinearSteps`."""
    if adapter.transfer_function is None:
        if mi.is_spectral:
            raise ValueError("dvr: quadrature 'preintegrated' and 'adaptive' need an RGB or "
                             "monochromatic variant; use quadrature 'riemann' in spectral variants")
        return LinearSteps(adapter)
    if mi.is_spectral:
        raise ValueError("dvr: quadrature 'preintegrated' and 'adaptive' need an RGB or "
                         "monochromatic variant (the spectral colour model is not linear); use "
                         "quadrature 'riemann' in spectral variants")
    m = adapter.medium
    tensor = m.data_tensor()
    key = (m, m.compiled, m.scale_value, float(dx), tensor.array.index, m.table_range)
    return ClassifiedSteps(adapter, store.get("segments", key, lambda: segments_of(m, dx), hold=(tensor,)))


def segments_of(medium, dx) -> TransferFunctionSegments:
    """The pre-integrated segments of a ``tfmedium`` at step dx, built now: its table spans its
    ``table_range`` (a brick's: its whole volume's), else its data's range."""
    return TransferFunctionSegments(medium, dx, medium.table_range or medium.data_range())


class StepEnds(NamedTuple):
    """Both ends of a step: the world points ``p_front``, ``p_back`` and the samples there
    (``front``, ``back``: :meth:`dvr_mi.media.adapters.MediumAdapter.field`)."""
    p_front: object
    p_back: object
    front: tuple
    back: tuple


class ClassifiedSteps:
    """The steps of a ``tfmedium``: the data value at both ends of a step (``front[0]``,
    ``back[0]``: :meth:`dvr_mi.media.adapters.MediumAdapter.field`), classified by the
    pre-integrated ``segments`` of its transfer function at the step dx
    (:class:`dvr_mi.rules.preintegrated.tables.TransferFunctionSegments`)."""

    def __init__(self, adapter, segments):
        self.adapter, self.segments = adapter, segments

    def segment(self, front, back, h, full, wavelengths, active):
        """(sigma, colour) of the step of length h (``full``: h = dx, from the table)."""
        sigma, colour = self.segments.optics(front[0], back[0], h, full, active)
        return mi.Spectrum(sigma), spectrum_of(colour)

    def segment_depth(self, front, back, h, active):
        """The step's optical depth alone (shadow rays)."""
        return mi.Spectrum(h * self.segments.mean_sigma(front[0], back[0], active))

    def segment_exact(self, front, back, h, active):
        """(tau, C) of the step integrated exactly, without the table (clipped steps)."""
        tau, C, _ = self.segments.exact(front[0], back[0], h, active)
        return mi.Spectrum(tau), spectrum_of(C)

    def segment_replay(self, ends: "StepEnds", h, wavelengths, replay, active):
        """The step's adjoint: its exact integral's panels replayed, the samples at the world
        points of its ``ends`` taken again attached (:func:`dvr_mi.rules.preintegrated.tables.segment_replay`)."""
        p_front, p_back, front, back = ends
        m, profile = self.adapter.medium, self.segments.profile
        knots = AttachedKnots(profile, m.tf_values.array, m.scale_param)
        expand = self.adapter.adjoint == dr.ADMode.Backward

        def attached():
            return knots, m.eval_data(p_front, active, expand), m.eval_data(p_back, active, expand)
        return segment_replay(profile, attached, front[0], back[0], h, replay, active)

    def hides_features(self, s0, s_mid, s1, active):
        """Lanes where the data between three samples of a sub-step, bent as far again as the
        midpoint bends from the chord, could cross a transfer-function control point that the
        samples' range does not hold."""
        lo = dr.minimum(dr.minimum(s0[0], s1[0]), s_mid[0])
        hi = dr.maximum(dr.maximum(s0[0], s1[0]), s_mid[0])
        # less the float32 rounding of the samples, which no finer sub-step removes
        delta = 2.0 * dr.abs(s_mid[0] - 0.5 * (s0[0] + s1[0])) - 1e-6 * dr.maximum(dr.abs(lo), dr.abs(hi))
        return active & (delta > 0.0) & self.segments.profile.hides_knots(lo, hi, delta)


class LinearSteps:
    """The steps of a Mitsuba medium: sigma_t and the albedo at both ends of a step
    (``front[1]``, ``front[2]``), each linear along it, integrated exactly."""

    def __init__(self, adapter):
        self.adapter = adapter

    def segment_exact(self, front, back, h, active):
        tau, C, _ = segment_integral(linear_ends(front, back), mi.Float(0.0), mi.Float(1.0), h, active)
        return mi.Spectrum(spectrum_of(tau)), spectrum_of(C)

    def segment_replay(self, ends: "StepEnds", h, wavelengths, replay, active):
        p_front, p_back, front, back = ends
        field = self.adapter.field

        def attached():
            return (linear_ends(field(p_front, wavelengths, active), field(p_back, wavelengths, active)),
                    mi.Float(0.0), mi.Float(1.0))
        return segment_replay(linear_ends(front, back), attached, mi.Float(0.0), mi.Float(1.0), h, replay, active)

    @staticmethod
    def hides_features(s0, s_mid, s1, active):
        return mi.Bool(False)      # sigma_t and the albedo are the data: no features between

    def segment(self, front, back, h, full, wavelengths, active):
        tau, C = self.segment_exact(front, back, h, active)
        alpha = 1.0 - dr.exp(-tau)
        colour = dr.select(alpha > 0.0, C / dr.select(alpha > 0.0, alpha, 1.0), 0.0)
        return dr.select(h > 0.0, tau / dr.select(h > 0.0, h, 1.0), 0.0), colour

    @staticmethod
    def segment_depth(front, back, h, active):
        return 0.5 * h * (front[1] + back[1])


def linear_ends(front, back):
    """The :class:`dvr_mi.rules.preintegrated.tables.LinearEnds` profile of a step of a Mitsuba
    medium between its two samples (:meth:`dvr_mi.media.adapters.MitsubaAdapter.field`:
    (0, sigma_t, albedo))."""
    return LinearEnds((channels(front[2]), channels(front[1])), (channels(back[2]), channels(back[1])))


def channels(spectrum):
    """The channels of a ``mi.Spectrum`` as a list of Floats."""
    return [spectrum[i] for i in range(dr.size_v(mi.Spectrum))] if dr.size_v(mi.Spectrum) > 1 else [mi.Float(spectrum[0])]


def spectrum_of(values):
    """A ``mi.Spectrum`` from a list of channels (one: grey)."""
    if len(values) == 1:
        return mi.Spectrum(values[0])
    return mi.Spectrum(mi.Color3f(*values)) if dr.size_v(mi.Spectrum) == 3 else mi.Spectrum(values[0])


class PreintegratedRule(RiemannRule):
    """Pre-integrated classification: step k runs between consecutive samples of the data,
    at boundaries x_0 = a, x_j = min(b, a + (j - u) dx) (j >= 1; with jitter the first step is
    u' = 1 - u of a step long), and is integrated exactly for data linear between its two
    samples, with the attenuation inside it kept (:mod:`dvr_mi.rules.preintegrated.tables`). Each step
    samples the data once (the back sample is the next step's front); full steps read the
    medium's 2-D table at dx, the clipped first and last steps are integrated exactly at render
    time. The step is shaded at its midpoint, with the segment's colour. Its adjoint (shading
    ``emission``) replays each step's exact integral panel by panel, attached to the data, the
    transfer function's values and the scale (:func:`dvr_mi.rules.preintegrated.tables.segment_replay`): the
    gradient of the exact integral, of which the table's full steps are the bilinear
    interpolation.

    Worked numbers: a = 0, b = 1, dx = 0.4, u = 0 gives n = 3 steps [0, 0.4], [0.4, 0.8],
    [0.8, 1] (the last clipped, integrated exactly); u = 0.5 gives [0, 0.2], [0.2, 0.6], [0.6, 1].
    """

    name = "preintegrated"
    differentiable = True

    def prepare(self, media, dx) -> list:
        """Each medium's steps at dx (:func:`steps_of`)."""
        return [steps_of(adapter, dx, media.store) for adapter in media.adapters]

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
            sigma, c = media.each_prepared(seg.idx, active, lambda st, m: st.segment(front, back, h, full, wavelengths, m),
                                           (mi.Spectrum(0.0), mi.Spectrum(0.0)))
        tangent = None
        if replaying:
            # the step's panels propagate their own contributions
            # (:func:`dvr_mi.rules.preintegrated.tables.segment_replay`), a forward-mode tangent returned
            mode, δL = seen.adjoint
            replay = Replay(mode, δL, seen.T, seen.rest, mi.Float)
            ends, h, wavelengths = StepEnds(seg.at(step.lo), seg.at(step.hi), front, back), step.h, seg.ray.wavelengths
            tangent = media.each_prepared(seg.idx, active, lambda st, m: (
                st.segment_replay(ends, h, wavelengths, replay, m),), (mi.Spectrum(0.0),))[0]
        return StepOptics(sigma, c, carry, tangent)

    def depth(self, media, seg: Segment, step: Step, carry, active):
        front, back, carry = self.samples(media, seg, step.k, carry, active, True)
        h = step.h
        depth = media.each_prepared(seg.idx, active, lambda st, m: (st.segment_depth(front, back, h, m),),
                                    (mi.Spectrum(0.0),))[0]
        return depth, carry
