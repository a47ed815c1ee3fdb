"""The ``dvr`` integrator: classical direct volume rendering by ray casting.

Defined against the current Mitsuba variant when imported; :mod:`dvr_mi.plugins` re-imports it
for each variant.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from .constants import KernelConstants
from .geometry import ray_box, single_box
from .compositing import alpha_from_optical_depth, compensated, over, over_adjoint, under
from .media import NO_MEDIUM, SceneMedia
from .params import PropReader
from .quadrature import RULES
from .rays import tiled_pixels
from .gradients import GRADIENT_MODES
from .skipping import DEFAULT_BLOCK
from .shading import SHADING_MODES, ShadingParams, parse_gradient_opacity

COMPOSITING = ("front_to_back", "back_to_front")

#: A boundary query after a crossing starts this far past it (relative to the distance and the
#: size of the coordinates), so the crossed surface is not found again. Distances along the ray
#: are kept exact: the offset never shortens a segment.
BOUNDARY_OFFSET = 1e-5

#: Shadow rays stop marching beyond this optical depth (transmittance < 1e-7).
SHADOW_DEPTH = 16.0


@dataclass
class RenderContext:
    """What one render needs, resolved once before tracing (never per sample).

    A dataclass on purpose: Dr.Jit walks it wherever a loop or branch captures it, and so finds
    the sampler's state as loop state (as a plain class, Monte Carlo light sampling in nested
    loops failed: "computation references variables from a loop that was optimized away")."""
    media: SceneMedia
    dx: mi.Float         # the step in world units, read from memory (no recompilation)
    tau_stop: mi.Float   # optical depth at which a ray counts as opaque (inf: never)
    scene_bbox: mi.ScalarBoundingBox3f
    diagonal: float      # of the scene's bounding box
    background: bool     # evaluate I0 (an emitter can be seen)
    shade: object = None     # the shading mode, prepared for this scene
    skipping: bool = False   # macrocells exist (empty-space skipping on)
    grey: bool = False       # every medium's extinction is grey: optical depth is one Float
    environment: object = None   # the scene's environment emitter
    area_emitters: bool = False  # some shape emits (opaque surfaces can be the background)
    sampler: object = None   # this render's sampler (Monte Carlo light sampling)
    u: object = None         # this render's per-ray jitter offsets
    pilot: object = None     # adaptive quadrature: each ray's radiance from a pilot pass
    bricked: bool = False    # a medium owns only part of its samples (a brick)
    box: tuple = None        # the scene is one box holding medium 0: (lo, hi) read from memory


def true_origin(sensor, ray):
    """Where a ``radiancemeter``'s rays really start: Mitsuba moves their origin 8.9e-5 world
    units (``math::RayEpsilon``, absolute) along the ray, which skips a scene of size 1e-6
    entirely; dvr builds its own primary rays and starts them at the sensor's position, so a
    radiancemeter measures at any world scale. (Perspective and orthographic cameras start at
    their ``near_clip`` plane, a parameter the user sets: kept.)"""
    origin = mi.Point3f(sensor.world_transform().translation())
    dr.eval(origin)                        # read from memory: another position, the same kernel
    return dr.gather(mi.Point3f, origin, dr.zeros(mi.UInt32, dr.width(ray.d)))


def propagate(mode, δL, Lo, active, δL_out):
    """One differentiable contribution Lo of an adjoint pass: backpropagated as δL Lo (Backward;
    returns δL_out unchanged) or its tangent added to δL_out (Forward). Lanes outside ``active``
    contribute nothing; a contribution that does not depend on any parameter is no error."""
    Lo = dr.select(active & dr.isfinite(Lo), Lo, 0.0)
    if mode == dr.ADMode.Backward:
        dr.backward_from(δL * Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        return δL_out
    return δL_out + type(δL_out)(dr.forward_to(Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad))


def least(tau):
    """The smallest channel of an optical depth (a Float already is one: no lane reduction)."""
    return tau if isinstance(tau, mi.Float) else dr.min(tau)


class DVRIntegrator(mi.ad.integrators.common.RBIntegrator):
    r"""
    .. _integrator-dvr:

    Direct volume rendering (:monosp:`dvr`)
    ---------------------------------------

    .. pluginparameters::

     * - step_size
       - |float|
       - Ray-marching step in world units (``adaptive``: the largest sub-step). (Default: half
         the smallest voxel edge of the scene's media, a quarter for ``adaptive``; for
         homogeneous media the bounding-shape diagonal / 512)
     * - compositing
       - |string|
       - ``front_to_back`` ('over', with early ray termination) or ``back_to_front`` ('under',
         from the background towards the eye). Both give the same image. (Default:
         ``front_to_back``)
     * - shading
       - |string|
       - Sample shading: ``emission`` (the classified colour is emitted; classical DVR),
         ``phong`` (the seed's ambient + diffuse + specular model with the scene's directional,
         point and spot lights and gradient normals) or ``single_scatter`` (physically based
         single scattering: albedo x phase x light x shadow transmittance; not differentiable).
         (Default: ``emission``)
     * - gradient
       - |string|
       - Normals for ``phong``: ``precomputed`` (central differences at the voxel centres,
         trilinearly interpolated) or ``on_the_fly`` (central differences of the interpolated
         field at the sample). (Default: ``precomputed``)
     * - ambient
       - |float| or |rgb|
       - Ambient light I_a of ``phong``. (Default: the constant environment's radiance, else 1)
     * - ambient_weight, diffuse, specular
       - |float|
       - Phong term weights k_a, k_d, k_s. (Default: 0.1, 0.7, 0.2, as VTK)
     * - shininess
       - |float|
       - Phong exponent n. (Default: 10)
     * - two_sided
       - |bool|
       - Light both sides of a gradient surface, abs(N . L). (Default: |true|, as VTK)
     * - gradient_opacity
       - |string|
       - ``"g f; g f; ..."``: multiply sigma_t by a piecewise-linear function of abs(grad f) (VTK's
         gradient opacity), any shading mode. (Default: off)
     * - termination
       - |float|
       - Accumulated opacity in (0, 1] at which a front-to-back ray stops; 1 disables early ray
         termination. The bias is at most (1 - termination) times the radiance behind.
         (Default: 0.999)
     * - jitter
       - |bool|
       - Random offset of the samples within their steps, per ray (turns wood-grain artefacts into
         noise that averages out over samples per pixel); ``false`` gives the deterministic Riemann
         sum. (Default: |true|)
     * - background
       - |bool|
       - Add the background term I0: the radiance of the environment emitter (or of an emitting
         surface) where the ray ends, attenuated by the volume. (Default: |true|)
     * - max_steps
       - |int|
       - Largest number of steps of one ray segment; a step size that would need more along the
         scene's diagonal is an error, not a hang. (Default: 16777216)
     * - max_segments
       - |int|
       - Largest number of medium boundaries one ray crosses. (Default: 256)
     * - empty_space_skipping
       - |bool|
       - Skip samples in macrocells where the medium's extinction is 0 for the current transfer
         function (front-to-back and shadow rays; the image is unchanged). (Default: |true|)
     * - macrocell_size
       - |int|
       - Voxels per macrocell edge for empty-space skipping. (Default: 4)
     * - quadrature
       - |string|
       - How each step is integrated (:mod:`dvr_mi.quadrature`): ``riemann`` (the seed's Riemann
         sum, one sample per step), ``preintegrated`` (the exact emission-absorption integral of
         each step for data linear between its two samples: a 2-D table over the front and back
         values for full steps, exact integration for clipped ones; ``tfmedium`` and Mitsuba's
         media, RGB and monochromatic variants) or ``adaptive`` (pre-integrated steps halved
         until an embedded error estimate meets ``tolerance``). ``riemann`` only in adjoint
         passes. (Default: ``riemann``)
     * - tolerance
       - |float|
       - ``adaptive``: the relative error (of max(L, 1e-3)) a ray may have. (Default: 1e-3)
     * - brick_aovs
       - |bool|
       - Add AOV channels ``T`` (the ray's transmittance) and ``t_entry`` (where it enters the
         scene's ``tfmedium`` brick): what sort-last compositing needs
         (:mod:`dvr_mi.distributed` sets it). (Default: |false|)
     * - steps_aov
       - |bool|
       - Add an AOV channel ``steps``: the number of samples each ray took (a cost map, and the
         sample count of the benchmarks). (Default: |false|)

    For each camera ray, the media along the ray (shapes with a ``null`` BSDF and an interior
    medium, and the sensor's medium) are found, the ray is clipped to each and marched with a
    fixed step: at each sample the medium gives an extinction sigma_t and a colour c
    (``tfmedium``: from its transfer function; ``homogeneous``/``heterogeneous``: c = albedo),
    alpha = 1 - exp(-sigma_t dx), and the samples are composited. A shape with any other BSDF is
    opaque: the ray ends there and its emission (if any) is the background.

    Differentiable (reverse and forward mode, Mitsuba's RB pattern): the adjoint pass replays the
    front-to-back march from the primal radiance in constant memory
    (:func:`dvr_mi.compositing.over_adjoint`); ``single_scatter`` is not differentiable.

    .. tabs::

        .. code-tab:: xml

            <integrator type="dvr">
                <float name="step_size" value="0.004"/>
                <boolean name="jitter" value="false"/>
            </integrator>
    """

    def __init__(self, props):
        super().__init__(props)
        r = PropReader(props, "dvr", ignore=("max_depth", "rr_depth", "hide_emitters"))
        self.step_size = r.float("step_size", None, minimum=0.0, exclusive_minimum=True)
        self.compositing = r.enum("compositing", "front_to_back", COMPOSITING)
        self.shading = r.enum("shading", "emission", tuple(SHADING_MODES))
        grad_opacity = r.string("gradient_opacity", None)
        self.shading_params = ShadingParams(
            mode=self.shading,
            gradient=r.enum("gradient", "precomputed", GRADIENT_MODES),
            ambient=r.colour("ambient", None),
            k_ambient=r.float("ambient_weight", 0.1, minimum=0.0),
            k_diffuse=r.float("diffuse", 0.7, minimum=0.0),
            k_specular=r.float("specular", 0.2, minimum=0.0),
            shininess=r.float("shininess", 10.0, minimum=0.0),
            two_sided=r.bool("two_sided", True),
            gradient_opacity=None if grad_opacity is None else parse_gradient_opacity(grad_opacity))
        self.termination = r.float("termination", 0.999, minimum=0.0, exclusive_minimum=True, maximum=1.0)
        self.jitter = r.bool("jitter", True)
        self.background = r.bool("background", True)
        self.max_steps = r.int("max_steps", 1 << 24, minimum=1, maximum=1 << 31)
        self.max_segments = r.int("max_segments", 256, minimum=1)
        self.steps_aov = r.bool("steps_aov", False)
        self.brick_aovs = r.bool("brick_aovs", False)
        self.skipping = r.bool("empty_space_skipping", True)
        self.macrocell_size = r.int("macrocell_size", DEFAULT_BLOCK, minimum=1, maximum=256)
        self.quadrature = r.enum("quadrature", "riemann", tuple(RULES))
        self.tolerance = r.float("tolerance", 1e-3, minimum=0.0, exclusive_minimum=True, maximum=0.5)
        r.finish()
        self.rule = RULES[self.quadrature](self.tolerance)
        self._sensor = None
        self._prepared = None

    def aov_names(self):
        return (["steps"] if self.steps_aov else []) + (["T", "t_entry"] if self.brick_aovs else [])

    # -- per render ----------------------------------------------------------------------------
    def use_sensor(self, scene, sensor):
        """Remember the sensor of this render (its medium, a radiancemeter's true origin)."""
        self._sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        self.use_sensor(scene, sensor)
        size = self._sensor.film().crop_size()
        if size[0] < 1 or size[1] < 1:
            raise ValueError(f"dvr: the film is {size[0]}x{size[1]} pixels; width and height must be >= 1")
        return super().render(scene, sensor, seed, spp, develop, evaluate)

    def sample_rays(self, scene, sensor, sampler):
        """Mitsuba's primary rays (as ``RBIntegrator.sample_rays``: a pixel's samples are
        neighbouring lanes), with the pixels in tiles (:func:`dvr_mi.rays.tiled_pixels`) rather
        than rows, so that the rays of a SIMD packet traverse the volume together."""
        film = sensor.film()
        size = film.crop_size()
        border = film.rfilter().border_size()
        if film.sample_border():
            size += 2 * border
        spp = sampler.sample_count()
        idx = dr.arange(mi.UInt32, dr.prod(size) * spp) // dr.opaque(mi.UInt32, spp)
        pos = mi.Vector2i(tiled_pixels(idx, int(size[0]), int(size[1])))
        if film.sample_border():
            pos -= border
        pos += mi.Vector2i(film.crop_offset())
        pos_f = mi.Vector2f(pos) + sampler.next_2d()
        scale = dr.rcp(mi.ScalarVector2f(film.crop_size()))
        offset = -mi.ScalarVector2f(film.crop_offset()) * scale
        aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Vector2f(0.0)
        time = sensor.shutter_open()
        if sensor.shutter_open_time() > 0:
            time += sampler.next_1d() * sensor.shutter_open_time()
        wavelength = sampler.next_1d() if mi.is_spectral else 0.0
        ray, weight = sensor.sample_ray_differential(time, wavelength, dr.fma(pos_f, scale, offset), aperture)
        if sensor.class_name() == "RadianceMeter":
            ray.o = true_origin(sensor, ray)
        # box filter: splat at the pixel itself (as Mitsuba does)
        return ray, weight, mi.Vector2f(pos) if film.rfilter().is_box_filter() else pos_f

    @contextlib.contextmanager
    def prepared(self, ctx):
        """Primal renders within this block use ``ctx`` (from :meth:`prepare_context`) instead of
        preparing their own: a frozen frame (:mod:`dvr_mi.frozen`) prepares on the host first."""
        self._prepared = ctx
        try:
            yield ctx
        finally:
            self._prepared = None

    def prepare_context(self, scene, sensor=None, adjoint=None) -> RenderContext:
        """What a render needs; ``adjoint``: the dr.ADMode of an adjoint pass, which skips
        empty space only where no skipped sample has a derivative (see
        :meth:`SceneMedia.prepare_skipping`)."""
        media = SceneMedia(scene, sensor, adjoint)
        bbox = scene.bbox()
        diag = float(dr.norm(bbox.extents())) if bbox.valid() else 0.0
        step = self.step_size
        if step is None:
            step = media.default_step() * self.rule.default_step_factor
            if not math.isfinite(step):
                step = diag / 512.0 if diag > 0 else 1.0
        if diag / step > self.max_steps:
            raise ValueError(
                f"dvr: parameter 'step_size' = {step:g} needs up to {diag / step:.3g} steps along the "
                f"scene's diagonal ({diag:g}), more than max_steps = {self.max_steps}; use a larger "
                "step_size or raise max_steps")
        # back-to-front never stops early, so neither does the replay of a back-to-front primal
        no_stop = self.termination >= 1.0 or self.compositing == "back_to_front"
        tau_stop = math.inf if no_stop else -math.log1p(-self.termination)
        skipping = self.skipping and media.prepare_skipping(self.macrocell_size)
        self.rule.prepare(media, step)
        bricked = media.bricked
        if bricked and (self.quadrature != "riemann" or self.compositing != "front_to_back"
                        or self.shading == "single_scatter" or len(media) != 1):
            raise ValueError(
                "dvr: a tfmedium 'brick' renders with quadrature 'riemann', compositing 'front_to_back' "
                "and shading 'emission' or 'phong', as the only medium of its scene (each sample of the "
                "global grid belongs to one brick; pre-integrated steps, back-to-front walks and shadow "
                "rays would cross into other bricks)")
        box = single_box(scene, sensor)
        consts = KernelConstants([step, tau_stop] + ([*box[0], *box[1]] if box else []))
        ctx = RenderContext(
            media=media, dx=consts[0], skipping=skipping, grey=media.grey_extinction(),
            environment=scene.environment(),
            area_emitters=any(s.emitter() is not None for s in scene.shapes()),
            tau_stop=consts[1], scene_bbox=bbox, diagonal=diag, bricked=bricked,
            background=self.background and len(scene.emitters()) > 0,
            box=None if box is None else (mi.Point3f(*[consts[2 + i] for i in range(3)]),
                                          mi.Point3f(*[consts[5 + i] for i in range(3)])))
        ctx.shade = SHADING_MODES[self.shading](
            self.shading_params, scene, ctx,
            lambda p, d, dist, idx, active: self.transmittance(scene, ctx, p, d, dist, idx, active))
        return ctx

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        self.use_sensor(scene, sensor)
        return super().render_forward(scene, params, sensor, seed, spp)

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        self.use_sensor(scene, sensor)
        return super().render_backward(scene, params, grad_in, sensor, seed, spp)

    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        """Primal: the pixel radiance. Forward / Backward (Mitsuba's RB pattern: a primal pass,
        then this one with the primal radiance as ``state_in``): the front-to-back march replayed
        (:meth:`replay_front_to_back`), whichever compositing order rendered the primal (both give
        the same image, so the same gradient)."""
        primal = mode == dr.ADMode.Primal
        if not primal and not self.rule.differentiable:
            raise NotImplementedError(
                f"dvr: quadrature '{self.quadrature}' is not differentiable (its tables and "
                "sub-steps have no adjoint pass); use quadrature 'riemann' for gradients")
        if not primal and self.shading == "single_scatter":
            raise NotImplementedError(
                "dvr: shading 'single_scatter' is not differentiable (its shadow rays have no "
                "adjoint pass); use shading 'emission' or 'phong' for gradients")
        if primal and self._prepared is not None:
            ctx = self._prepared
        else:
            ctx = self.prepare_context(scene, self._sensor, adjoint=None if primal else mode)
        ray = mi.Ray3f(dr.detach(ray))
        active = mi.Bool(active)
        u = sampler.next_1d(active) if self.jitter else mi.Float(0.0)
        ctx.sampler, ctx.u = sampler, u
        if not primal:
            L = mi.Spectrum(state_in)
            δL = mi.Spectrum(δL if δL is not None else 0.0)
            *_, δL_out = self.front_to_back(scene, ctx, ray, u, active, march=True, mode=mode, L=L, δL=δL)
            return δL_out, active, [], L
        if self.rule.pilot is not None:
            ctx.pilot = self.pilot_radiance(scene, ctx, ray, u, active)
        if self.compositing == "front_to_back":
            L, tau, I0, _, _, steps, _ = self.front_to_back(scene, ctx, ray, u, active, march=True)
            L += dr.exp(-tau) * I0
            if dr.hint(self.brick_aovs, mode="scalar"):
                return L, active, ([mi.Float(steps)] if self.steps_aov else []) + self.brick_outputs(ctx, ray, tau), L
        else:
            _, _, I0, t_end, medium_end, _, _ = self.front_to_back(scene, ctx, ray, u, active, march=False)
            # Two kernels, so that each calls Shape::compute_surface_interaction from one place
            # (two call sites in one kernel can make Dr.Jit 1.5.0 abort, see next_boundary).
            dr.eval(I0, t_end, medium_end, u)
            L, steps = self.back_to_front(scene, ctx, ray, u, t_end, medium_end, I0, active)
        return L, active, [mi.Float(steps)] if self.steps_aov else [], L

    def brick_outputs(self, ctx, ray, tau):
        """The AOVs of a brick's render: [transmittance, t_entry] (where the ray enters the
        brick's owned box, at 0 for a camera inside it, inf where it misses: the visibility
        order in which :mod:`dvr_mi.distributed` composites the bricks)."""
        T = dr.exp(-least(tau))
        if not ctx.bricked:
            return [T, mi.Float(0.0)]
        hit, t0, t1 = ctx.media.owned(mi.UInt32(0), ray)
        t_entry = dr.maximum(t0, 0.0)
        return [T, dr.select(hit & (t1 > t_entry), t_entry, dr.inf)]

    def pilot_radiance(self, scene, ctx, ray, u, active):
        """Each ray's radiance (largest channel, background included) by the rule's pilot rule
        (the adaptive rule's error budget is relative to it), in a kernel of its own."""
        rule, self.rule = self.rule, self.rule.pilot
        try:
            L, tau, I0, *_ = self.front_to_back(scene, ctx, ray, u, active, march=True)
        finally:
            self.rule = rule
        level = dr.max(L + dr.exp(-tau) * I0)
        dr.eval(level)
        return level

    # -- the ray walk --------------------------------------------------------------------------
    def next_boundary(self, scene, ray, t, offset, active):
        """The next surface along ``ray`` after distance t (past it when ``offset``):
        (preliminary intersection, t_hit along ``ray`` (inf where nothing is hit), query ray).

        Only a preliminary intersection: the full surface interaction (a Dr.Jit callable) is
        computed at one call site, in the camera walk. With that callable at two call sites of
        one kernel (camera and shadow or backward walks), Dr.Jit 1.5.0 can emit it twice and LLVM
        aborts the process ("invalid redefinition of function"); the other walks start in a
        known medium and follow boundaries with :meth:`medium_after`."""
        eps = BOUNDARY_OFFSET * (t + dr.max(dr.abs(ray.o)))
        start = dr.select(offset, t + eps, t)
        query = mi.Ray3f(ray)
        query.o = dr.fma(ray.d, start, ray.o)
        query.maxt = dr.inf
        pi = scene.ray_intersect_preliminary(query, active=active)
        return pi, dr.select(pi.is_valid(), start + pi.t, dr.inf), query

    def ray_end(self, ctx, ray):
        """Distance at which ``ray`` leaves the scene's bounding box (0 if it misses it)."""
        hit, _, t1 = ray_box(ray.o, ray.d, ctx.scene_bbox.min, ctx.scene_bbox.max)
        return dr.select(hit & (t1 > 0), t1, 0.0)

    @staticmethod
    def ray_flags(ctx):
        """What the camera walk's surface interactions compute: the position and geometric
        normal (the media on either side), plus UV and shading frame where an emitting surface
        can be the background (its radiance may be textured)."""
        return mi.RayFlags.All if ctx.area_emitters else mi.RayFlags.Minimal

    @staticmethod
    def crosses(pi, active):
        """Lanes whose hit is a medium boundary (null BSDF) the ray passes through."""
        return active & pi.is_valid() & mi.has_flag(pi.shape.bsdf().flags(), mi.BSDFFlags.Null)

    @staticmethod
    def medium_after(media, idx, pi):
        """Medium index after crossing the hit shape: its exterior medium when the ray was in
        its interior medium (leaving it), else its interior medium (entering it). For closed,
        non-overlapping shapes this is Mitsuba's ``target_medium``."""
        inner = media.index_of(pi.shape.interior_medium())
        outer = media.index_of(pi.shape.exterior_medium())
        return dr.select(idx == inner, outer, inner)

    def emitted_background(self, scene, ctx, si, query, active, escaped=False):
        """I0: radiance of what the ray sees where it ends: the environment (called directly,
        not through an emitter pointer, so a new scene reuses the kernel) where it hits nothing
        more (or ``escaped``: it left the scene's bounding box; ``si`` None: every lane did), or
        an emitting surface."""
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
            I0 = dr.select(hit, mi.Spectrum(si.emitter(scene).eval(si, hit)), I0)
        return I0

    def front_to_back(self, scene, ctx, ray, u, active, march, mode=dr.ADMode.Primal, L=None, δL=None):
        """Walk the ray front to back through its media, marching each one ('over') when
        ``march`` (:meth:`walk_front_to_back`; in a scene that is one box of medium, its one
        segment from a slab test, :meth:`box_front_to_back`)."""
        walk = self.walk_front_to_back if ctx.box is None else self.box_front_to_back
        return walk(scene, ctx, ray, u, active, march, mode, L, δL)

    def box_front_to_back(self, scene, ctx, ray, u, active, march, mode=dr.ADMode.Primal, L=None, δL=None):
        """:meth:`walk_front_to_back` where the scene is one box holding medium 0 and nothing
        else (:func:`dvr_mi.geometry.single_box`): the ray's one segment in it from a slab test,
        no surface query; every ray ends escaping the scene (the background, if any, is the
        environment). The same results to rounding (the boundaries' distances)."""
        primal = mode == dr.ADMode.Primal
        media = ctx.media
        t_far = self.ray_end(ctx, ray)
        t_out = t_far * (1.0 + BOUNDARY_OFFSET) + 1e-3 * ctx.diagonal
        L = mi.Spectrum(0.0 if primal else L)
        δL_out = mi.Spectrum(0.0)
        tau = mi.Float(0.0) if ctx.grey else mi.Spectrum(0.0)
        steps = mi.UInt32(0)
        idx = mi.UInt32(0)
        if march:
            hit, t0, t1 = ray_box(ray.o, ray.d, *ctx.box)
            a, b = media.clip(idx, ray, dr.maximum(t0, 0.0), dr.minimum(t1, t_far))
            inside = mi.Bool(active) & hit & (t1 > 0.0)
            if primal:
                L, tau, steps = self.march_front_to_back(ctx, ray, idx, a, b, u, L, tau, steps, inside)
            else:
                L, tau, δL_out = self.replay_front_to_back(ctx, ray, idx, a, b, u, L, tau, δL, δL_out, mode, inside)
        I0, δL_out = self.background_term(scene, ctx, None, ray, active, True, tau, mode, δL, δL_out)
        return L, tau, I0, mi.Float(t_out), mi.UInt32(NO_MEDIUM), steps, δL_out

    def background_term(self, scene, ctx, si, query, ends, escaped, tau, mode, δL, δL_out):
        """(I0, δL_out) of the lanes ``ends`` (:meth:`emitted_background`); in an adjoint pass
        the term T I0 is differentiated in I0 and propagated (:func:`propagate`), I0 detached."""
        if mode == dr.ADMode.Primal:
            return self.emitted_background(scene, ctx, si, query, ends, escaped), δL_out
        with dr.resume_grad():
            bg = self.emitted_background(scene, ctx, si, query, ends, escaped)
            δL_out = propagate(mode, δL, dr.exp(-tau) * bg, ends, δL_out)
        return dr.detach(bg), δL_out

    @dr.syntax
    def walk_front_to_back(self, scene, ctx, ray, u, active, march, mode=dr.ADMode.Primal, L=None, δL=None):
        """Walk the ray front to back through its media, marching each one ('over') when
        ``march``. Returns (L, tau, I0, t_end, medium_end, steps, δL_out): radiance without
        background, optical depth, the background radiance, where / in which medium the ray ends
        (an opaque surface, or just outside the scene's bounding box for rays that escape), the
        number of samples taken (counted only with ``steps_aov``), and the image tangent (Forward
        mode). In Forward / Backward mode ``L`` is the primal radiance, peeled by the replay, and
        ``δL`` the adjoint radiance."""
        primal = mode == dr.ADMode.Primal
        media = ctx.media
        t_far = self.ray_end(ctx, ray)
        t_out = t_far * (1.0 + BOUNDARY_OFFSET) + 1e-3 * ctx.diagonal  # clear of every shape
        t = mi.Float(0.0)
        idx = mi.UInt32(media.sensor_index())
        L = mi.Spectrum(0.0 if primal else L)
        δL_out = mi.Spectrum(0.0)
        I0 = mi.Spectrum(0.0)
        tau = mi.Float(0.0) if ctx.grey else mi.Spectrum(0.0)
        t_end = mi.Float(t_far)
        segments = mi.UInt32(0)
        steps = mi.UInt32(0)
        alive = mi.Bool(active)
        while dr.hint(alive, label="dvr: media along the ray (front to back)"):
            pi, t_hit, query = self.next_boundary(scene, ray, t, segments > 0, alive)
            # the one call site; UV and shading frame only where an emitting surface needs them
            si = pi.compute_surface_interaction(query, self.ray_flags(ctx), alive)
            crossing = self.crosses(pi, alive)
            # The segment just walked lies in the medium on the incoming side of the boundary
            # at its end (as that boundary's normal says), so a camera inside a volume, or on
            # its face, needs no sensor medium; past other surfaces the medium carries on.
            boundary = crossing & ((si.shape.interior_medium() != None) | (si.shape.exterior_medium() != None))  # noqa: E711
            idx = dr.select(boundary, media.index_of(si.target_medium(-query.d)), idx)
            if dr.hint(march, mode="scalar"):
                inside = alive & (idx != NO_MEDIUM)
                a, b = media.clip(idx, ray, t, dr.minimum(t_hit, t_far))
                if dr.hint(primal, mode="scalar"):
                    L, tau, steps = self.march_front_to_back(ctx, ray, idx, a, b, u, L, tau, steps, inside)
                else:
                    L, tau, δL_out = self.replay_front_to_back(ctx, ray, idx, a, b, u, L, tau, δL, δL_out,
                                                               mode, inside)
            # a crossing on the far face of the scene's bounding box is the last: nothing lies
            # beyond it, so the ray escapes without a query that would find nothing
            escaped = crossing & (t_hit >= t_far * (1.0 - BOUNDARY_OFFSET))
            ends = alive & (~crossing | escaped)
            bg, δL_out = self.background_term(scene, ctx, si, query, ends, escaped, tau, mode, δL, δL_out)
            I0[ends] = bg
            t_end[ends] = dr.select(pi.is_valid() & ~escaped, dr.minimum(t_hit, t_far), t_out)
            idx[boundary] = media.index_of(si.target_medium(query.d))
            t[crossing] = t_hit
            segments += 1
            alive = crossing & ~escaped & (segments < self.max_segments) & (least(tau) < ctx.tau_stop)
        return L, tau, I0, t_end, idx, steps, δL_out

    def march_start(self, ctx, ray, idx, a, b, u, tau, active):
        """The state a front-to-back march of [a, b] starts from (the primal's and the replay's):
        (steps n, step index k, active lanes, T = exp(-tau), the Kahan compensations of the
        optical depth and the radiance, the skipping state of :meth:`unit_rays`)."""
        n = self.rule.num_steps(a, b, ctx.dx, self.max_steps, u)
        k = mi.UInt32(0)
        if ctx.bricked:
            # a brick marches only its own samples of the global grid [a, b): those from the first
            # at or past its entry to the last before its exit (a sample on a face: the far brick)
            hit, o0, o1 = ctx.media.owned(idx, ray)
            first = self.rule.first_at_or_past(o0, a, b, ctx.dx, u, n)
            last = dr.maximum(self.rule.first_at_or_past(o1, a, b, ctx.dx, u, n), first)
            k = dr.select(hit, first, n)
            n = dr.select(hit, last, n)
        active = active & (k < n) & (least(tau) < ctx.tau_stop)
        unit_ray, t_check = self.unit_rays(ctx, idx, ray)
        return n, k, active, dr.exp(-tau), type(tau)(0.0), mi.Spectrum(0.0), unit_ray, t_check

    @dr.syntax
    def march_front_to_back(self, ctx, ray, idx, a, b, u, L, tau, steps, active):
        """March [a, b] of one medium front to back: C += T alpha c, tau += sigma h, T = exp(-tau)
        (both sums compensated within the segment)."""
        n, k, active, T, tau_comp, L_comp, unit_ray, t_check = self.march_start(ctx, ray, idx, a, b, u, tau, active)
        carry = self.rule.start(ctx.media)
        while dr.hint(active, label="dvr: march (front to back)"):
            t_k, h, t_lo, t_hi = self.rule.step(a, b, ctx.dx, k, u)
            p = ray(t_k)
            sample, k_next, t_check = self.skip(ctx, unit_ray, idx, t_lo, t_hi, a, k, u, t_check, active)
            # a real branch on the CPU too: a packet of rays in empty cells skips the work
            if sample:
                sigma, c, carry = self.rule.optics(ctx.media, idx, ray, a, b, ctx.dx, k, u, t_k, h, carry, sample,
                                                   seen=(L, T, ctx.pilot))
                if sample & (dr.max(sigma) > 0.0):         # a transparent sample adds nothing
                    Le, sigma = ctx.shade(idx, p, -ray.d, ray.wavelengths, sigma, c, sample)
                    L, L_comp, tau, tau_comp, T = over(L, L_comp, T, tau, tau_comp,
                                                       (sigma[0] if ctx.grey else sigma) * h, Le)
                if dr.hint(self.steps_aov, mode="scalar"):
                    steps += 1
            k = k_next
            active &= (k < n) & (least(tau) < ctx.tau_stop)
        return compensated(L, L_comp), tau, steps

    @dr.syntax
    def replay_front_to_back(self, ctx, ray, idx, a, b, u, L, tau, δL, δL_out, mode, active):
        """The adjoint side of :meth:`march_front_to_back`: the same samples again (skipping
        only where it leaves out no derivative; transparent samples are evaluated too), each
        evaluated attached to the parameters (masks, not branches), ``L`` (the
        radiance still to come) peeled by its emission, and its contribution
        (:func:`dvr_mi.compositing.over_adjoint`) backpropagated scaled by ``δL`` (Backward) or
        its tangent added to ``δL_out`` (Forward). Constant memory per ray: nothing is taped.
        Early termination stops where the primal stopped (the same optical depth): the gradient
        of what was rendered."""
        n, k, active, T, tau_comp, L_comp, unit_ray, t_check = self.march_start(ctx, ray, idx, a, b, u, tau, active)
        while dr.hint(active, label="dvr: march (adjoint replay)"):
            t_k, h, t_lo, t_hi = self.rule.step(a, b, ctx.dx, k, u)
            p = ray(t_k)
            sample, k_next, t_check = self.skip(ctx, unit_ray, idx, t_lo, t_hi, a, k, u, t_check, active)
            with dr.resume_grad():
                sigma, c = ctx.media.eval(idx, p, ray.wavelengths, sample)
                Le, sigma = ctx.shade(idx, p, -ray.d, ray.wavelengths, sigma, c, sample)
                tau_k = dr.select(sample, (sigma[0] if ctx.grey else sigma) * h, 0.0)
                L, L_comp, tau, tau_comp, T, Lo = over_adjoint(L, L_comp, T, tau, tau_comp, tau_k, Le)
                δL_out = propagate(mode, δL, Lo, sample, δL_out)
            k = k_next
            active &= (k < n) & (least(tau) < ctx.tau_stop)
        return compensated(L, L_comp), tau, δL_out

    def unit_rays(self, ctx, idx, ray):
        """What :meth:`skip` needs, set up before a march: (each lane's ray in its macrocell
        grid, or None without skipping; the ray parameter of the next macrocell lookup)."""
        if not ctx.skipping:
            return None, mi.Float(dr.inf)
        return ctx.media.unit_rays(idx, ray), mi.Float(-dr.inf)

    @dr.syntax
    def skip(self, ctx, unit_ray, idx, t, t_hi, a, k, u, t_check, active):
        """(lanes that evaluate this step, next step index, next lookup): with empty-space
        skipping, the macrocell is looked up when a step whose interval [t, t_hi] (a sample:
        t = t_hi) starts past t_check. A step that lies inside an empty block is not evaluated
        and the march jumps to the first step that reaches past the block (a little before its
        exit, so nothing of a non-empty cell is lost); in a non-empty cell the steps up to the
        exit of the non-empty block around it need no lookup."""
        if dr.hint(not ctx.skipping, mode="scalar"):
            return active, k + 1, t_check
        sample = mi.Bool(active)
        k_next = k + 1
        if active & (t >= t_check):                     # a branch: skipped inside a block
            empty, t_exit = ctx.media.empty_exit(idx, unit_ray, t, active)
            edge = t_exit - 1e-3 * ctx.dx
            empty &= t_hi <= edge
            k_jump = mi.UInt32(dr.clip(self.rule.index_past(edge, a, ctx.dx, u), 0.0, 4294967040.0))
            k_next = dr.select(empty, dr.maximum(k + 1, k_jump), k + 1)
            sample = active & ~empty
            t_check = dr.select(empty, t_check, t_exit)
        return sample, k_next, t_check

    @dr.syntax
    def transmittance(self, scene, ctx, o, d, dist, idx, active):
        """Transmittance from o (in medium idx) along the unit direction d over a distance dist
        (inf: out of the scene), through the media on the way with the same quadrature; 0 where
        an opaque surface is in between. For shadow rays."""
        media = ctx.media
        ray = mi.Ray3f(o, d)
        t_far = self.ray_end(ctx, ray)
        idx = mi.UInt32(idx)           # a copy: the caller's medium index must not change
        t = mi.Float(0.0)
        tau = mi.Spectrum(0.0)
        segments = mi.UInt32(0)
        alive = mi.Bool(active)
        while dr.hint(alive, label="dvr: shadow ray"):
            pi, t_hit, _ = self.next_boundary(scene, ray, t, segments > 0, alive)
            end = dr.minimum(dr.minimum(t_hit, dist), t_far)
            a, b = media.clip(idx, ray, t, end)
            tau = self.optical_depth(ctx, ray, idx, a, b, tau, alive & (idx != NO_MEDIUM))
            before_light = alive & pi.is_valid() & (t_hit < dist)
            crossing = self.crosses(pi, before_light)
            tau[before_light & ~crossing] = dr.inf          # an opaque surface casts a shadow
            idx[crossing] = self.medium_after(media, idx, pi)
            t[crossing] = t_hit
            segments += 1
            alive = crossing & (segments < self.max_segments) & (dr.min(tau) < SHADOW_DEPTH)
        return dr.exp(-tau)

    @dr.syntax
    def optical_depth(self, ctx, ray, idx, a, b, tau, active):
        """tau + the optical depth of [a, b] in medium idx (the integrator's quadrature rule)."""
        n = self.rule.num_steps(a, b, ctx.dx, self.max_steps, ctx.u)
        k = mi.UInt32(0)
        active = active & (k < n)
        unit_ray, t_check = self.unit_rays(ctx, idx, ray)
        carry = self.rule.start(ctx.media)
        while dr.hint(active, label="dvr: shadow march"):
            t_k, h, t_lo, t_hi = self.rule.step(a, b, ctx.dx, k, ctx.u)
            sample, k_next, t_check = self.skip(ctx, unit_ray, idx, t_lo, t_hi, a, k, ctx.u, t_check, active)
            if sample:
                d_tau, carry = self.rule.depth(ctx.media, idx, ray, a, b, ctx.dx, k, ctx.u, t_k, h, carry, sample)
                tau += d_tau
            k = k_next
            active &= (k < n) & (dr.min(tau) < SHADOW_DEPTH)
        return tau

    @dr.syntax
    def back_to_front(self, scene, ctx, ray, u, t_end, idx, I0, active):
        """Walk the ray back from where it ends (t_end, in medium idx) to the eye, compositing
        'under' from the background I0. Samples sit where the front-to-back walk puts them."""
        media = ctx.media
        idx = mi.UInt32(idx)           # a copy: the caller's array must not change
        back = mi.Ray3f(ray)
        back.o = ray(t_end)
        back.d = -ray.d
        s = mi.Float(0.0)              # distance walked back from t_end
        C = mi.Spectrum(I0)
        steps = mi.UInt32(0)
        segments = mi.UInt32(0)
        alive = mi.Bool(active) & (t_end > 0)
        while dr.hint(alive, label="dvr: media along the ray (back to front)"):
            pi, s_hit, query = self.next_boundary(scene, back, s, True, alive)
            s_hit = dr.minimum(s_hit, t_end)
            crossing = self.crosses(pi, alive) & (s_hit < t_end)
            # the same rule as the front-to-back walk: the medium on the incoming side of the
            # boundary at the stretch's end (this walk runs in a kernel of its own, see sample())
            si = pi.compute_surface_interaction(query, mi.RayFlags.All, crossing)
            boundary = crossing & ((si.shape.interior_medium() != None) | (si.shape.exterior_medium() != None))  # noqa: E711
            idx = dr.select(boundary, media.index_of(si.target_medium(-query.d)), idx)
            inside = alive & (idx != NO_MEDIUM)
            a, b = media.clip(idx, ray, t_end - s_hit, t_end - s)
            C = self.march_back_to_front(ctx, ray, idx, a, b, u, C, inside)
            if dr.hint(self.steps_aov, mode="scalar"):
                steps += dr.select(inside, self.rule.num_steps(a, b, ctx.dx, self.max_steps, u), 0)
            idx[boundary] = media.index_of(si.target_medium(query.d))
            s[crossing] = s_hit
            segments += 1
            alive = crossing & (segments < self.max_segments)
        return C, steps

    @dr.syntax
    def march_back_to_front(self, ctx, ray, idx, a, b, u, C, active):
        """March [a, b] of one medium from b to a: C = alpha c + (1 - alpha) C (compensated within
        the segment)."""
        k = self.rule.num_steps(a, b, ctx.dx, self.max_steps, u)
        active = active & (k > 0)
        comp = mi.Spectrum(0.0)
        carry = self.rule.start(ctx.media)
        while dr.hint(active, label="dvr: march (back to front)"):
            k -= 1
            t_k, h, _, _ = self.rule.step(a, b, ctx.dx, k, u)
            p = ray(t_k)
            sigma, c, carry = self.rule.optics(ctx.media, idx, ray, a, b, ctx.dx, k, u, t_k, h, carry, active,
                                               forward=False, seen=(mi.Spectrum(0.0), mi.Float(1.0), ctx.pilot))
            Le, sigma = ctx.shade(idx, p, -ray.d, ray.wavelengths, sigma, c, active)
            C, comp = under(C, comp, alpha_from_optical_depth(sigma * h), Le)
            active &= k > 0
        return compensated(C, comp)

    def to_string(self):
        return (f"DVRIntegrator[step_size={self.step_size}, compositing={self.compositing}, "
                f"shading={self.shading}, termination={self.termination}, jitter={self.jitter}]")


mi.register_integrator("dvr", lambda props, cls=DVRIntegrator: cls(props))
