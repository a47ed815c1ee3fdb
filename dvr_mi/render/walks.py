"""The walks of the ``dvr`` integrator: where along a ray its segments begin and end.

A walk follows a ray through the scene's boundaries (shapes with a ``null`` BSDF and a medium on
a side), finds the medium of each stretch and hands each one to a march (:mod:`dvr_mi.render.marches`):

* :func:`front_to_back`: from the eye, marching 'over' (primal and adjoint), or only finding where
  the ray ends and what it sees there (the background I0) for a back-to-front render; in a scene
  that is one box of medium, the one segment comes from a slab test (:func:`box_front_to_back`);
* :func:`back_to_front`: from where the ray ends back to the eye, compositing 'under' from I0;
* :func:`transmittance`: shadow rays (optical depth only).

Each takes the prepared :class:`dvr_mi.render.context.RenderContext` (read only) and explicit per-ray
state, and returns named results (:class:`WalkEnd`, :class:`BackToFront`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from ..rules.compositing import PRIMAL, Pass, least
from ..space.geometry import ray_box
from ..core.constants import SHADOW_DEPTH
from .marches import Radiance, march_back_to_front, march_front_to_back, optical_depth, propagate
from ..media.adapters import NO_MEDIUM
from ..rules.steps import Segment

#: A boundary query after a crossing starts this far past it (relative to the distance and the
#: size of the coordinates), so the crossed surface is not found again. Distances along the ray
#: are kept exact: the offset never shortens a segment.
BOUNDARY_OFFSET = 1e-5


@dataclass
class WalkEnd:
    """What a front-to-back walk found (Dr.Jit-traversable): the radiance it marched
    (:class:`dvr_mi.render.marches.Radiance`: without the background), the background radiance I0
    where the ray ends, that distance ``t_end`` (an opaque surface, or just outside the scene's
    bounding box for rays that escape) and the ``medium`` the ray ends in."""
    acc: Radiance
    I0: mi.Spectrum
    t_end: mi.Float
    medium: mi.UInt32


@dataclass
class BackToFront:
    """The radiance at the eye of a back-to-front walk (background included) and the number of
    samples it took (counted with ``steps_aov``)."""
    L: mi.Spectrum
    steps: mi.UInt32


# -- boundaries ----------------------------------------------------------------------------------
def next_boundary(scene, ray, t, offset, active):
    """The next surface along ``ray`` after distance t (past it when ``offset``):
    (preliminary intersection, t_hit along ``ray`` (inf where nothing is hit), query ray).

    Only a preliminary intersection: the full surface interaction (a Dr.Jit callable) is
    computed at one call site per kernel. With that callable at two call sites of one kernel
    (camera and shadow or backward walks), Dr.Jit 1.5.0 can emit it twice and LLVM aborts the
    process ("invalid redefinition of function"); shadow rays start in a known medium and follow
    boundaries with :func:`medium_after`, the back-to-front walk runs in a kernel of its own."""
    eps = BOUNDARY_OFFSET * (t + dr.max(dr.abs(ray.o)))
    start = dr.select(offset, t + eps, t)
    query = mi.Ray3f(ray)
    query.o = dr.fma(ray.d, start, ray.o)
    query.maxt = dr.inf
    pi = scene.ray_intersect_preliminary(query, active=active)
    return pi, dr.select(pi.is_valid(), start + pi.t, dr.inf), query


def ray_end(ctx, ray):
    """Distance at which ``ray`` leaves the scene's bounding box (0 if it misses it)."""
    hit, _, t1 = ray_box(ray.o, ray.d, ctx.scene_bbox.min, ctx.scene_bbox.max)
    return dr.select(hit & (t1 > 0), t1, 0.0)


def ray_flags(ctx):
    """What the camera walk's surface interactions compute: the position and geometric normal
    (the media on either side), plus UV and shading frame where an emitting surface can be the
    background (its radiance may be textured)."""
    return mi.RayFlags.All if ctx.area_emitters else mi.RayFlags.Minimal


def crosses(pi, active):
    """Lanes whose hit is a medium boundary (null BSDF) the ray passes through."""
    return active & pi.is_valid() & mi.has_flag(pi.shape.bsdf().flags(), mi.BSDFFlags.Null)


def medium_boundary(si, crossing):
    """Lanes whose crossed surface has a medium on some side (other null surfaces leave the
    medium as it is)."""
    return crossing & ((si.shape.interior_medium() != None) | (si.shape.exterior_medium() != None))  # noqa: E711


class Boundary(NamedTuple):
    """The next boundary of a walk that stands at t in medium ``before`` (:func:`boundary_from`):
    the preliminary hit ``pi`` at ``t_hit`` of the ``query`` ray, its surface interaction ``si``,
    whether the ray ``crossing`` goes on through it, whether that is a medium ``boundary``, and
    ``idx``, the medium of the stretch up to it (the one on its incoming side where it bounds one)."""
    pi: object
    t_hit: object
    query: object
    si: object
    crossing: object
    boundary: object
    idx: object


def boundary_from(ctx, ray, t, idx, offset, active) -> Boundary:
    """The walk's next :class:`Boundary` from t in medium ``idx`` (``offset``: t is on a surface).
    Its one call of ``compute_surface_interaction`` per kernel (:func:`next_boundary`): UV and
    shading frame only where an emitting surface needs them."""
    pi, t_hit, query = next_boundary(ctx.scene, ray, t, offset, active)
    si = pi.compute_surface_interaction(query, ray_flags(ctx), active)
    crossing = crosses(pi, active)
    boundary = medium_boundary(si, crossing)
    idx = dr.select(boundary, ctx.media.index_of(si.target_medium(-query.d)), idx)
    return Boundary(pi, t_hit, query, si, crossing, boundary, idx)


def medium_after(media, idx, pi):
    """Medium index after crossing the hit shape: its exterior medium when the ray was in its
    interior medium (leaving it), else its interior medium (entering it). For closed,
    non-overlapping shapes this is Mitsuba's ``target_medium``."""
    inner = media.index_of(pi.shape.interior_medium())
    outer = media.index_of(pi.shape.exterior_medium())
    return dr.select(idx == inner, outer, inner)


# -- the background --------------------------------------------------------------------------------
def emitted_background(ctx, si, query, active, escaped=False):
    """I0: radiance of what the ray sees where it ends: the environment (called directly, not
    through an emitter pointer, so a new scene reuses the kernel) where it hits nothing more (or
    ``escaped``: it left the scene's bounding box; ``si`` None: every lane did), or an emitting
    surface."""
    I0 = mi.Spectrum(0.0)
    if not ctx.background:
        return I0
    missed = mi.Bool(active) if si is None else active & (~si.is_valid() | escaped)
    if ctx.environment is not None:
        env_si = dr.zeros(mi.SurfaceInteraction3f)
        env_si.wi, env_si.wavelengths = -query.d, query.wavelengths
        I0 = dr.select(missed, mi.Spectrum(ctx.environment.eval(env_si, missed)), I0)
    if ctx.area_emitters:
        hit = active & ~missed
        I0 = dr.select(hit, mi.Spectrum(si.emitter(ctx.scene).eval(si, hit)), I0)
    return I0


def background_term(ctx, si, query, ends, escaped, acc, pass_: Pass):
    """(I0 of the lanes ``ends``, the radiance state): in an adjoint pass the term T I0 is
    differentiated in I0 and propagated (:func:`dvr_mi.render.marches.propagate`), I0 detached."""
    if pass_.primal:
        return emitted_background(ctx, si, query, ends, escaped), acc
    with dr.resume_grad():
        bg = emitted_background(ctx, si, query, ends, escaped)
        δL_out = propagate(pass_.mode, pass_.δL, dr.exp(-acc.tau) * bg, ends, acc.δL)
    return dr.detach(bg), Radiance(acc.L, acc.tau, acc.steps, δL_out)


# -- front to back ---------------------------------------------------------------------------------
def front_to_back(ctx, ray, inputs, active, march, pass_: Pass = PRIMAL, L=None) -> WalkEnd:
    """Walk the ray front to back through its media, marching each one ('over') when ``march``
    (:func:`surface_front_to_back`; in a scene that is one box of medium, its one segment from a
    slab test, :func:`box_front_to_back`). In an adjoint pass (``pass_``: its mode, Forward /
    Backward, and the adjoint radiance δL) ``L`` is the primal radiance, peeled by the replay."""
    walk = surface_front_to_back if ctx.box is None else box_front_to_back
    return walk(ctx, ray, inputs, active, march, pass_, Radiance.start(ctx, L))


def box_front_to_back(ctx, ray, inputs, active, march, pass_: Pass, acc) -> WalkEnd:
    """:func:`surface_front_to_back` where the scene is one box holding medium 0 and nothing else
    (:func:`dvr_mi.space.geometry.single_box`): the ray's one segment in it from a slab test, no surface
    query; every ray ends escaping the scene (the background, if any, is the environment). The
    same results to rounding (the boundaries' distances)."""
    t_far = ray_end(ctx, ray)
    t_out = t_far * (1.0 + BOUNDARY_OFFSET) + 1e-3 * ctx.diagonal
    if march:
        idx = mi.UInt32(0)
        hit, t0, t1 = ray_box(ray.o, ray.d, *ctx.box)
        a, b = ctx.media.clip(idx, ray, dr.maximum(t0, 0.0), dr.minimum(t1, t_far))
        inside = mi.Bool(active) & hit & (t1 > 0.0)
        acc = march_front_to_back(ctx, Segment(ray, idx, a, b, ctx.dx, inputs.u), inputs, acc, inside, pass_)
    I0, acc = background_term(ctx, None, ray, active, True, acc, pass_)
    return WalkEnd(acc, I0, mi.Float(t_out), mi.UInt32(NO_MEDIUM))


@dr.syntax
def surface_front_to_back(ctx, ray, inputs, active, march, pass_: Pass, acc) -> WalkEnd:
    """Walk the ray from the eye boundary by boundary: the stretch up to each boundary lies in
    the medium on the incoming side of it (as the boundary's normal says), so a camera inside a
    volume, or on its face, needs no sensor medium; past other surfaces the medium carries on.
    Each stretch is marched when ``march``; the walk ends at an opaque surface, when the ray
    leaves the scene's bounding box, after ``max_segments`` boundaries or where the ray is
    opaque."""
    media = ctx.media
    t_far = ray_end(ctx, ray)
    t_out = t_far * (1.0 + BOUNDARY_OFFSET) + 1e-3 * ctx.diagonal  # clear of every shape
    t = mi.Float(0.0)
    idx = mi.UInt32(media.sensor_index())
    I0 = mi.Spectrum(0.0)
    t_end = mi.Float(t_far)
    segments = mi.UInt32(0)
    alive = mi.Bool(active)
    while dr.hint(alive, label="dvr: media along the ray (front to back)"):
        pi, t_hit, query, si, crossing, boundary, idx = boundary_from(ctx, ray, t, idx, segments > 0, alive)
        if dr.hint(march, mode="scalar"):
            a, b = media.clip(idx, ray, t, dr.minimum(t_hit, t_far))
            acc = march_front_to_back(ctx, Segment(ray, idx, a, b, ctx.dx, inputs.u), inputs, acc,
                                      alive & (idx != NO_MEDIUM), pass_)
        # a crossing on the far face of the scene's bounding box is the last: nothing lies
        # beyond it, so the ray escapes without a query that would find nothing
        escaped = crossing & (t_hit >= t_far * (1.0 - BOUNDARY_OFFSET))
        ends = alive & (~crossing | escaped)
        bg, acc = background_term(ctx, si, query, ends, escaped, acc, pass_)
        I0[ends] = bg
        t_end[ends] = dr.select(pi.is_valid() & ~escaped, dr.minimum(t_hit, t_far), t_out)
        idx[boundary] = media.index_of(si.target_medium(query.d))
        t[crossing] = t_hit
        segments += 1
        alive = crossing & ~escaped & (segments < ctx.max_segments) & (least(acc.tau) < ctx.tau_stop)
    return WalkEnd(acc, I0, t_end, idx)


def pilot_radiance(ctx, ray, inputs, active):
    """Each ray's radiance (largest channel, background included) by the rule's pilot rule (the
    adaptive rule's error budget is relative to it), in a kernel of its own."""
    end = front_to_back(ctx.with_rule(ctx.rule.pilot), ray, inputs, active, march=True)
    level = dr.max(end.acc.L + dr.exp(-end.acc.tau) * end.I0)
    dr.eval(level)
    return level


# -- back to front ---------------------------------------------------------------------------------
@dr.syntax
def back_to_front(ctx, ray, inputs, end: WalkEnd, active) -> BackToFront:
    """Walk the ray back from where it ends (``end``: t_end, in its medium) to the eye,
    compositing 'under' from the background I0. Samples sit where the front-to-back walk puts
    them. Runs in a kernel of its own (see :func:`next_boundary`)."""
    scene, media = ctx.scene, ctx.media
    t_end = end.t_end
    idx = mi.UInt32(end.medium)    # a copy: the caller's array must not change
    back = mi.Ray3f(ray)
    back.o = ray(t_end)
    back.d = -ray.d
    s = mi.Float(0.0)              # distance walked back from t_end
    C = mi.Spectrum(end.I0)
    steps = mi.UInt32(0)
    segments = mi.UInt32(0)
    alive = mi.Bool(active) & (t_end > 0)
    while dr.hint(alive, label="dvr: media along the ray (back to front)"):
        pi, s_hit, query = next_boundary(scene, back, s, True, alive)
        s_hit = dr.minimum(s_hit, t_end)
        crossing = crosses(pi, alive) & (s_hit < t_end)
        # the same rule as the front-to-back walk: the medium on the incoming side of the
        # boundary at the stretch's end
        si = pi.compute_surface_interaction(query, mi.RayFlags.All, crossing)
        boundary = medium_boundary(si, crossing)
        idx = dr.select(boundary, media.index_of(si.target_medium(-query.d)), idx)
        inside = alive & (idx != NO_MEDIUM)
        a, b = media.clip(idx, ray, t_end - s_hit, t_end - s)
        seg = Segment(ray, idx, a, b, ctx.dx, inputs.u)
        C = march_back_to_front(ctx, seg, inputs, C, inside)
        if dr.hint(ctx.count_steps, mode="scalar"):
            steps += dr.select(inside, ctx.rule.num_steps(seg, ctx.max_steps), 0)
        idx[boundary] = media.index_of(si.target_medium(query.d))
        s[crossing] = s_hit
        segments += 1
        alive = crossing & (segments < ctx.max_segments)
    return BackToFront(C, steps)


# -- projections -----------------------------------------------------------------------------------
@dr.syntax
def project(ctx, ray, inputs, active, acc, visit):
    """(what ``visit`` made of the ray's data from ``acc`` on, the background I0): the ray
    walked from the eye boundary by boundary as :func:`surface_front_to_back` walks it, each
    stretch in a medium handed to ``visit(segment, acc, mask) -> acc`` (a
    :class:`dvr_mi.rules.projection.Projection`: nothing skipped, every sample may be the
    extreme; an :class:`dvr_mi.rules.projection.IsoHit`: the walk ends at the first crossing)."""
    media = ctx.media
    t_far = ray_end(ctx, ray)
    t = mi.Float(0.0)
    idx = mi.UInt32(media.sensor_index())
    I0 = mi.Spectrum(0.0)
    segments = mi.UInt32(0)
    alive = mi.Bool(active)
    while dr.hint(alive, label="dvr: media along the ray (projection)"):
        pi, t_hit, query, si, crossing, boundary, idx = boundary_from(ctx, ray, t, idx, segments > 0, alive)
        a, b = media.clip(idx, ray, t, dr.minimum(t_hit, t_far))
        acc = visit(Segment(ray, idx, a, b, ctx.dx, inputs.u), acc, alive & (idx != NO_MEDIUM))
        escaped = crossing & (t_hit >= t_far * (1.0 - BOUNDARY_OFFSET))
        ends = alive & (~crossing | escaped)
        I0[ends] = emitted_background(ctx, si, query, ends, escaped)
        idx[boundary] = media.index_of(si.target_medium(query.d))
        t[crossing] = t_hit
        segments += 1
        alive = crossing & ~escaped & (segments < ctx.max_segments) & ~acc.done()
    return acc, I0


# -- shadow rays -----------------------------------------------------------------------------------
@dr.syntax
def transmittance(ctx, o, d, dist, idx, active, u):
    """Transmittance from o (in medium idx) along the unit direction d over a distance dist
    (inf: out of the scene), through the media on the way with the same quadrature and the
    jitter u; 0 where an opaque surface is in between. For shadow rays."""
    scene, media = ctx.scene, ctx.media
    ray = mi.Ray3f(o, d)
    t_far = ray_end(ctx, ray)
    idx = mi.UInt32(idx)           # a copy: the caller's medium index must not change
    t = mi.Float(0.0)
    tau = mi.Spectrum(0.0)
    segments = mi.UInt32(0)
    alive = mi.Bool(active)
    while dr.hint(alive, label="dvr: shadow ray"):
        pi, t_hit, _ = next_boundary(scene, ray, t, segments > 0, alive)
        end = dr.minimum(dr.minimum(t_hit, dist), t_far)
        a, b = media.clip(idx, ray, t, end)
        tau = optical_depth(ctx, Segment(ray, idx, a, b, ctx.dx, u), tau, alive & (idx != NO_MEDIUM))
        before_light = alive & pi.is_valid() & (t_hit < dist)
        crossing = crosses(pi, before_light)
        tau[before_light & ~crossing] = dr.inf          # an opaque surface casts a shadow
        idx[crossing] = medium_after(media, idx, pi)
        t[crossing] = t_hit
        segments += 1
        alive = crossing & (segments < ctx.max_segments) & (dr.min(tau) < SHADOW_DEPTH)
    return dr.exp(-tau)
