"""The ``split`` rule (:class:`SplitRule`): each step integrated over the pieces of every
trilinear cell it crosses (:mod:`dvr_mi.rules.split.pieces`), and what it prepares of each
medium of the scene (:func:`split_medium`: its :class:`dvr_mi.rules.split.volume.SplitVolume`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..compositing import Replay, alpha_from_optical_depth
from ...core.constants import SHADOW_DEPTH
from ..preintegrated.rule import PreintegratedRule
from ..steps import NO_SAMPLE, Segment, Step, StepOptics, step_optics
from .pieces import NodeShading
from .volume import RaySpan, SplitQuery, SplitVolume


def split_medium(adapter, store) -> "SplitMedium":
    """What the ``split`` rule reads of the medium of ``adapter``: a ``tfmedium``'s data and
    transfer function, or a ``heterogeneous`` medium's grid, as a
    :class:`dvr_mi.rules.split.volume.SplitVolume` (its cells' transparency bits kept in
    ``store``, a :class:`dvr_mi.core.stores.FrameStore`, by the data and the extinction's zero runs)."""
    medium = adapter.medium
    if adapter.transfer_function is not None:
        tensor = medium.data_tensor()
        volume = SplitVolume.of_tfmedium(
            medium, lambda key, build: store.get("clear cells", (medium, tensor.array.index) + key, build, hold=(tensor,)))
        return SplitMedium(adapter, volume)
    if adapter.tensor is None:
        raise ValueError(f"dvr: quadrature 'split' needs tfmedium or heterogeneous media (a grid to "
                         f"split at), got a '{medium.class_name()}' medium; use 'preintegrated' "
                         "or 'adaptive'")
    tensor = adapter.tensor
    volume = SplitVolume.of_heterogeneous(
        medium, adapter.volume, tensor,
        lambda key, build: store.get("clear cells", (medium, tensor.array.index) + key, build, hold=(tensor,)))
    return SplitMedium(adapter, volume)


class SplitMedium:
    """One medium as the ``split`` rule reads it: its ``volume`` (:class:`dvr_mi.rules.split.volume.SplitVolume`)
    and its adapter's macrocells (set before the rule prepares, :meth:`dvr_mi.media.scene_media.SceneMedia.prepare_skipping`)."""

    def __init__(self, adapter, volume):
        self.adapter, self.volume = adapter, volume

    def split(self, span: RaySpan, query: SplitQuery, active):
        """(tau, C, tangent) of the ray's ``span``, split at cells and control points as the
        ``query`` asks (:class:`dvr_mi.rules.split.volume.SplitQuery`), passing over empty macrocells."""
        return self.volume.split(span, query, active, self.adapter.grid)


class SplitRule(PreintegratedRule):
    """Analytic ray splitting (:mod:`dvr_mi.rules.split.pieces`): each step integrated over every trilinear
    cell it crosses, the cell's stretch split where the data's cubic turns and where it crosses a
    control point of the transfer function; the optical depth of each piece exact, its emission
    by parts, Gauss-Legendre on as many panels as its error bound needs (float64). ``tfmedium``
    and ``heterogeneous`` media, RGB and monochromatic variants; its adjoint replays each piece
    (shading ``emission``).

    With shading ``phong`` the lighting, and with gradient opacity its factor, are applied at the
    quadrature nodes (``node_shading``; :func:`dvr_mi.rules.split.pieces.shaded_emission`,
    :func:`dvr_mi.rules.split.pieces.modulated_piece`: estimates, not bounds). With shading ``emission``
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

    def prepare(self, media, dx) -> list:
        """What the rule reads of each medium (:func:`split_medium`)."""
        return [split_medium(adapter, media.store) for adapter in media.adapters]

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
        :func:`dvr_mi.rules.split.pieces.piece_room` shares it out), then the tolerance itself (the
        relative error of an optical depth that is not exact: gradient opacity)."""
        L = seen.L if seen is not None else mi.Spectrum(0.0)
        return [self.tolerance * dr.maximum(L[min(c, len(L) - 1)], 1e-3) for c in range(3)] + \
            [mi.Float(self.tolerance)]

    def optics(self, media, seg: Segment, step: Step, carry, active, forward=True, seen=None):
        replay = None
        if seen is not None and seen.adjoint is not None:
            # the pieces propagate their own contributions (:func:`dvr_mi.rules.split.pieces.replay_piece`)
            # and return detached values, a forward-mode tangent returned
            mode, δL = seen.adjoint
            replay = Replay(mode, δL, seen.T, seen.rest)
        query = SplitQuery(self.allowance(seen), replay, None if seen is None else seen.depth_left,
                           self.shading_at_nodes(seg, seen))
        tau, C, tangent = self.split(media, seg, step, query, active)
        # the opacity the compositing applies to this colour (its series for small depths), so
        # that alpha times the colour is C again
        sigma, colour = step_optics(tau, C, step.h, alpha_from_optical_depth(tau))
        return StepOptics(sigma, colour, carry, tangent if replay is not None else None)

    def shading_at_nodes(self, seg: Segment, seen):
        """The shading at the quadrature nodes along the segment's ray
        (:class:`dvr_mi.rules.split.pieces.NodeShading`), where the rule shades its nodes; else None."""
        if not self.node_shading or seen is None or seen.shade is None:
            return None
        shade, ray = seen.shade, seg.ray
        return NodeShading(lambda p, active: shade.node_factors(seg.idx, p, -ray.d, ray.wavelengths, active),
                           shade.lit, shade.modulate, ray)

    def project(self, media, seg: Segment, acc, active, steps):
        """``acc`` (:class:`dvr_mi.rules.projection.Projection`) and the segment's data, exactly
        (a segment is one step: ``steps`` do not apply): each trilinear cell's cubic (:meth:`dvr_mi.rules.split.volume.SplitVolume.project`)."""
        span = RaySpan(seg.ray, seg.a, seg.b, (mi.Bool(True), mi.Bool(True)))
        fields = media.each_prepared(seg.idx, active, lambda st, m: st.volume.project(span, acc, m), acc.fields())
        return type(acc)(*fields)

    def find_iso(self, media, seg: Segment, hit, active, isos, steps):
        """``hit`` (:class:`dvr_mi.rules.projection.IsoHit`) or the segment's first crossing of one
        of the ``isos``, exactly: the first root of a cell's cubic less the value
        (:meth:`dvr_mi.rules.split.volume.SplitVolume.find_iso`; skipping the macrocells without
        one where ``steps`` say so)."""
        span = RaySpan(seg.ray, seg.a, seg.b, (mi.Bool(True), mi.Bool(True)))
        fields = media.each_prepared(seg.idx, active, lambda st, m: st.volume.find_iso(span, hit, isos, m, steps.skip),
                                     hit.fields())
        return type(hit)(*fields)

    def depth(self, media, seg: Segment, step: Step, carry, active):
        tau, _, _ = self.split(media, seg, step, SplitQuery(depth_left=SHADOW_DEPTH), active)
        return tau, carry

    def split(self, media, seg: Segment, step: Step, query: SplitQuery, active):
        """(tau, C, tangent) of each lane's stretch of the step in its medium, split with each
        piece's error bounded (:meth:`SplitMedium.split`)."""
        span = RaySpan(seg.ray, step.lo, step.hi, self.ends(seg, step))
        return media.each_prepared(seg.idx, active, lambda st, m: st.split(span, query, m),
                                   (mi.Spectrum(0.0), mi.Spectrum(0.0), mi.Spectrum(0.0)))
