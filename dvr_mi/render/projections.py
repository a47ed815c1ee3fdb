"""A ray's pixel for ``dvr``'s blend modes other than ``composite`` (:class:`Projector`): the
projections of the data (``maximum``, ``minimum``, ``average``), the isosurface's first hit and
the X-ray (``additive``), walked by :func:`dvr_mi.render.walks.project` with the render's rule
(:mod:`dvr_mi.rules.projection`), and the adjoint pass of a maximum or minimum."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import walks
from .marches import step_range
from ..rules.compositing import Pass, propagate
from ..rules.projection import IsoHit, Projection, grey
from ..rules.steps import StepRange


class Projector:
    """What the ``dvr`` integrator's ``blend`` mode makes of a ray: ``blend``, ``window`` (lo, hi,
    read from memory) or None, the ``iso_count`` iso values read from memory (``isos``:
    KernelConstants, None without)."""

    def __init__(self, blend, window, isos, iso_count):
        self.blend, self.window, self.isos, self.iso_count = blend, window, isos, iso_count

    def iso_hit(self, ctx, ray, inputs, active):
        """(each ray's first crossing of the ``iso_values``, :class:`dvr_mi.rules.projection.IsoHit`;
        the background I0 where it has none)."""
        isos = [self.isos[k] for k in range(self.iso_count)]

        def visit(seg, acc, m):
            seg, steps = owned(ctx, seg)
            return ctx.rule.find_iso(ctx.media, seg, acc, m, isos, steps)
        return walks.project(ctx, ray, inputs, active, IsoHit.start(), visit)

    def pixel(self, ctx, ray, inputs, active):
        """(the pixel radiance of a blend mode other than ``composite``, the optical depth a
        brick's part of the ray stands for in the bricks' 'over' (inf at an isosurface's hit), and
        its :data:`dvr_mi.rules.projection.BRICK_FIELDS`): for a projection the transfer function's
        colour of the projected value where the ray met data (or its grey through the window),
        else I0."""
        media = ctx.media
        if self.blend == "additive":                    # the optical depth, as an X-ray
            end = walks.front_to_back(ctx, ray, inputs, active, march=True)
            tau = mi.Spectrum(end.acc.tau)
            L = mi.Spectrum(grey(tau, self.window)) if self.window is not None else dr.exp(-tau) * end.I0
            return L, mi.Spectrum(0.0), [mi.Float(tau[0])]     # a tfmedium's extinction is grey
        medium = media.adapters[0].medium
        if self.blend == "isosurface":
            acc, I0 = self.iso_hit(ctx, ray, inputs, active)
            hit = active & acc.hit()
            _, colour = medium.classify(mi.Float(acc.value), ray.wavelengths, hit)
            if getattr(ctx.shade, "lit", False):      # Phong's lighting at the hit, from the gradient
                F, _ = ctx.shade.lighting(mi.UInt32(0), ray(mi.Float(acc.t)), -ray.d, ray.wavelengths, hit)
                colour = colour * F
            return dr.select(hit, colour, I0), dr.select(hit, mi.Spectrum(dr.inf), 0.0), []

        acc, I0 = self.projection(ctx, ray, inputs, active)
        hit = active & acc.hit()
        if self.window is not None:
            L = dr.select(hit, mi.Spectrum(grey(acc.value(self.blend), self.window)), I0)
        else:
            L = dr.select(hit, medium.classify(acc.value(self.blend), ray.wavelengths, hit)[1], I0)
        return L, mi.Spectrum(0.0), acc.brick_fields()

    def projection(self, ctx, ray, inputs, active):
        """(each ray's :class:`dvr_mi.rules.projection.Projection`, the background I0)."""
        def visit(seg, acc, m):
            seg, steps = owned(ctx, seg)
            return ctx.rule.project(ctx.media, seg, acc, m, steps)
        return walks.project(ctx, ray, inputs, active, Projection.start(), visit)

    def adjoint(self, ctx, ray, inputs, active, adjoint: Pass):
        """The adjoint pass of a ``maximum`` or ``minimum``: the projection walked again (detached)
        to where its extreme lies, and the pixel there, the transfer function's colour (or the
        window's grey) of the data at that point, differentiated (the extreme's derivative is
        the data's at the point that attains it); a ray that met no data (its background) adds
        nothing. Returns the forward-mode tangent (0 in reverse mode)."""
        with dr.suspend_grad():
            acc, _ = self.projection(ctx, ray, inputs, active)
        hit = active & acc.hit()
        medium = ctx.media.adapters[0].medium
        p = ray(mi.Float(acc.extreme_at(self.blend)))
        with dr.resume_grad():
            s = medium.eval_data(p, hit, expand=True)
            if self.window is not None:
                colour = mi.Spectrum(grey(s, self.window))
            else:
                colour = medium.classify(s, ray.wavelengths, hit, expand=True)[1]
            return propagate(adjoint.mode, adjoint.δL, colour, hit, mi.Spectrum(0.0))



def owned(ctx, seg):
    """(the segment, its :class:`dvr_mi.rules.steps.StepRange`) a projection marches: a brick's
    own part of it (:func:`dvr_mi.render.marches.step_range`), skipping as the render does."""
    seg, first, end = step_range(ctx, seg)
    return seg, StepRange(first, end, ctx.projection_skip)
