"""What a ``dvr`` render prepares before tracing (:class:`RenderContext`, immutable) and what each
ray brings to it (:class:`RayInputs`).

The walks (:mod:`dvr_mi.render.walks`) and marches (:mod:`dvr_mi.render.marches`) read the context and never
write it; per-ray state (the sampler, the jitter, a pilot radiance) travels separately, as Dr.Jit
loop state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from . import walks
from ..core.constants import KernelConstants
from ..space.geometry import single_box
from ..media.scene_media import SceneMedia
from .shading import SHADING_MODES
from ..media.bricks import GHOST
from ..rules.projection import SKIPPING_BLENDS, ProjectionSkipping, iso_values_outside


class RenderContext:
    """What one render needs, resolved once before tracing and read-only after.

    A plain class on purpose: Dr.Jit does not traverse it as loop state (it would write every
    field back after each loop), so its arrays are constants of the kernels, and setting a field
    after construction is an error. Fields:

    * ``scene``: the scene rendered; ``media``: its media (:class:`dvr_mi.media.scene_media.SceneMedia`), ``rule``: the
      quadrature rule (:mod:`dvr_mi.rules.quadrature`), ``shade``: the shading mode
      (:mod:`dvr_mi.render.shading`);
    * ``dx``: the step in world units and ``tau_stop``: the optical depth at which a ray counts
      as opaque (inf: never), both read from memory (another value, the same kernel);
    * ``scene_bbox``, ``diagonal``: the scene's bounding box and its diagonal; ``box``: (lo, hi)
      where the scene is one box holding medium 0 (read from memory), else None;
    * ``background``: evaluate I0 (an emitter can be seen), ``environment``: the scene's
      environment emitter, ``area_emitters``: some shape emits;
    * ``skipping``: macrocells exist, ``grey``: every medium's extinction is grey (optical depth
      is one Float), ``bricked``: a medium owns only part of its samples (a brick);
      ``projection_skip``: how an isosurface skips macrocells
      (:class:`dvr_mi.rules.projection.ProjectionSkipping`; None: it samples every step);
    * ``max_steps``, ``max_segments``: the integrator's limits, ``count_steps``: count the
      samples (the ``steps`` AOV).
    """

    FIELDS = ("scene", "media", "rule", "shade", "dx", "tau_stop", "scene_bbox", "diagonal", "box", "background",
              "environment", "area_emitters", "skipping", "grey", "bricked", "projection_skip", "max_steps",
              "max_segments", "count_steps")

    def __init__(self, **fields):
        missing = set(self.FIELDS) - set(fields)
        unknown = set(fields) - set(self.FIELDS)
        if missing or unknown:
            raise TypeError(f"RenderContext: missing {sorted(missing)}, unknown {sorted(unknown)}")
        for name, value in fields.items():
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"RenderContext is prepared once and read-only (tried to set '{name}')")

    def with_rule(self, rule) -> "RenderContext":
        """The same context with another quadrature rule (a pilot pass)."""
        return RenderContext(**{**vars(self), "rule": rule})


@dataclass
class RayInputs:
    """What each ray of one render brings: the render's ``sampler`` (Monte Carlo light
    sampling), the ray's jitter ``u`` in [0, 1) (0 without jitter) and ``pilot``, its radiance
    from a pilot pass (the adaptive rule's error budget; None without one), ``primal``, in an
    adjoint pass its primal radiance (None in the primal). A dataclass, so that
    Dr.Jit carries the sampler's state through the loops that use it."""
    sampler: object
    u: mi.Float
    pilot: object = None
    primal: object = None


def step_size(integrator, media, diag) -> float:
    """The march step in world units: the ``step_size`` parameter, else the rule's share of the
    media's default step (half a voxel), else diag / 512 (homogeneous media); at most
    ``max_steps`` along the scene's diagonal."""
    step = integrator.step_size
    if step is None:
        step = media.default_step() * integrator.rule.default_step_factor
        if not math.isfinite(step):
            step = diag / 512.0 if diag > 0 else 1.0
    if diag / step > integrator.max_steps:
        raise ValueError(
            f"dvr: parameter 'step_size' = {step:g} needs up to {diag / step:.3g} steps along the "
            f"scene's diagonal ({diag:g}), more than max_steps = {integrator.max_steps}; use a larger "
            "step_size or raise max_steps")
    return step


def check_bricked(integrator, media, step):
    """A brick renders with the rules whose samples belong to one brick each: ``riemann`` (a
    sample's brick), ``preintegrated`` (a step's, by its back end: its front sample, up to a step
    before the brick's face, is read from the ghost voxels, so the step may be at most
    GHOST - 1 voxels long) and ``split`` (each part of a ray)."""
    if not media.bricked:
        return
    if (integrator.quadrature not in ("riemann", "preintegrated", "split") or integrator.compositing != "front_to_back"
            or integrator.shading == "single_scatter" or len(media) != 1):
        raise ValueError(
            "dvr: a tfmedium 'brick' renders with quadrature 'riemann', 'preintegrated' or 'split', compositing "
            "'front_to_back' and shading 'emission' or 'phong', as the only medium of its scene (each "
            "sample of the global grid, each pre-integrated step or each part of a ray belongs to one brick; "
            "adaptive sub-steps follow a pilot pass over the whole ray, back-to-front walks and shadow rays "
            "would cross into other bricks)")
    reach = (GHOST - 1) * min(m.min_voxel_size() for m in media.media)
    if integrator.quadrature == "preintegrated" and step > reach * (1 + 1e-6):
        raise ValueError(
            f"dvr: a tfmedium 'brick' renders quadrature 'preintegrated' with steps of at most {GHOST - 1} voxels "
            f"({reach:g}: a step's front sample is read from the brick's {GHOST} ghost voxels), got "
            f"step_size = {step:g}")


def projection_skipping(integrator, media):
    """How an isosurface skips macrocells (:class:`dvr_mi.rules.projection.ProjectionSkipping`
    over medium 0's :meth:`dvr_mi.media.adapters.TFAdapter.range_grid`), where skipping is on;
    else None."""
    if not (integrator.skipping and integrator.blend in SKIPPING_BLENDS):
        return None
    return ProjectionSkipping(media.adapters[0].range_grid(integrator.macrocell_size),
                              [integrator.isos[k] for k in range(len(integrator.iso_values))])


def check_blend(integrator, media):
    """A projection (``blend`` other than ``composite``) reads the data of one ``tfmedium`` (a brick's
    iso values are checked against the whole volume's range by :mod:`dvr_mi.distributed.bricked`)."""
    if integrator.blend in ("composite", "additive"):
        return
    if len(media) != 1 or media.adapters[0].transfer_function is None:
        kinds = ", ".join(f"'{m.class_name()}'" for m in media.media) or "none"
        raise ValueError(f"dvr: blend '{integrator.blend}' projects the data of one tfmedium; the scene's "
                         f"media: {kinds}")
    if not integrator.iso_values or media.bricked:   # the data's range is a reduction over the volume
        return
    complaint = iso_values_outside(integrator.iso_values, media.adapters[0].medium.data_range())
    if complaint:
        raise ValueError(complaint)


def prepare_context(integrator, scene, sensor=None, adjoint=None) -> RenderContext:
    """The :class:`RenderContext` of a render of ``scene`` by the ``dvr`` ``integrator``;
    ``adjoint``: the dr.ADMode of an adjoint pass, which skips empty space only where no skipped
    sample has a derivative (:meth:`dvr_mi.media.scene_media.SceneMedia.prepare_skipping`)."""
    media = SceneMedia(scene, sensor, adjoint, integrator.store, integrator.cuts)
    bbox = scene.bbox()
    diag = float(dr.norm(bbox.extents())) if bbox.valid() else 0.0
    step = step_size(integrator, media, diag)
    # back-to-front never stops early, so neither does the replay of a back-to-front primal
    no_stop = integrator.termination >= 1.0 or integrator.compositing == "back_to_front" or \
        integrator.blend == "additive"
    tau_stop = math.inf if no_stop else -math.log1p(-integrator.termination)
    skipping = integrator.skipping and media.prepare_skipping(integrator.macrocell_size)
    media.prepare_rule(integrator.rule, step)
    check_bricked(integrator, media, step)
    check_blend(integrator, media)
    box = single_box(scene, sensor, integrator.store)
    consts = KernelConstants([step, tau_stop] + ([*box[0], *box[1]] if box else []))
    ctx = None

    def transmittance(p, d, dist, idx, active, u):   # shadow rays, once ctx exists
        return walks.transmittance(ctx, p, d, dist, idx, active, u)

    shade = SHADING_MODES[integrator.shading](integrator.shading_params, scene, media, transmittance)
    ctx = RenderContext(
        scene=scene, media=media, rule=integrator.rule, shade=shade, dx=consts[0], tau_stop=consts[1],
        scene_bbox=bbox, diagonal=diag,
        box=None if box is None else (mi.Point3f(*[consts[2 + i] for i in range(3)]),
                                      mi.Point3f(*[consts[5 + i] for i in range(3)])),
        background=integrator.background and len(scene.emitters()) > 0,
        environment=scene.environment(), area_emitters=any(s.emitter() is not None for s in scene.shapes()),
        skipping=skipping, grey=media.grey_extinction(), bricked=media.bricked,
        projection_skip=projection_skipping(integrator, media),
        max_steps=integrator.max_steps, max_segments=integrator.max_segments, count_steps=integrator.steps_aov)
    return ctx
