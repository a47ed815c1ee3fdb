"""The ``dvr`` integrator: classical direct volume rendering by ray casting.

The plugin class holds the parameters and Mitsuba's entry points; a render follows the classical
ray-casting algorithm in modules of its own: prepare once (:mod:`dvr_mi.render.context`), set up each ray
(:meth:`DVRIntegrator.sample_rays`), walk its boundaries (:mod:`dvr_mi.render.walks`), march each
segment with a quadrature rule (:mod:`dvr_mi.render.marches`, :mod:`dvr_mi.rules.quadrature`) and composite
(:mod:`dvr_mi.rules.compositing`).

Defined against the current Mitsuba variant when imported; :mod:`dvr_mi.render.plugins` re-imports it
for each variant.
"""
from __future__ import annotations

import contextlib
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from . import walks
from ..media.bricks import brick_aovs, meets_owned
from .context import RayInputs, RenderContext, prepare_context
from .projections import Projector
from ..core.stores import FrameStore
from ..core.params import ParameterError, PropReader
from ..rules.compositing import Pass
from ..core.constants import KernelConstants
from ..rules.projection import BLENDS, BRICK_FIELDS, DATA_BLENDS, PROJECTING_RULES, parse_iso_values, parse_window
from ..space.cuts import cuts_from
from ..rules.quadrature import RULES
from .pixels import frame_lane, tiled_pixels
from ..media.normals import GRADIENT_MODES
from ..space.skipping import DEFAULT_BLOCK
from .shading import SHADING_MODES, ShadingParams, parse_gradient_opacity

COMPOSITING = ("front_to_back", "back_to_front")

#: The projections with an adjoint pass (:meth:`dvr_mi.render.projections.Projector.adjoint`).
DIFFERENTIABLE_PROJECTIONS = ("maximum", "minimum")

#: Samples (lanes) a part of :meth:`DVRIntegrator.render_parts` holds at least, and the most
#: parts of a frame: each part traces the march again (about 10 ms) and sets up the whole
#: frame's rays, so only frames of 4 parts' worth or more are split, in parts that stay large.
PART_LANES = 1 << 19
MAX_PARTS = 8

#: Seconds under which the rest of a frame in parts is traced in one launch.
REST_SECONDS = 1.0


def part_count(lanes):
    """Parts of a frame of ``lanes`` samples: one below 4 x :data:`PART_LANES` (a 512^2 frame at
    4 spp: 1 M samples), else up to :data:`MAX_PARTS` of at least :data:`PART_LANES`.

    >>> part_count(512 * 512 * 4), part_count(1024 * 1024 * 2), part_count(4096 * 4096 * 16)
    (1, 4, 8)
    """
    lanes = int(lanes)
    return 1 if lanes < 4 * PART_LANES else min(MAX_PARTS, lanes // PART_LANES)


def check_film(film):
    """``film``, or a ValueError where it has no pixels (a render would fail in the block)."""
    size = film.crop_size()
    if size[0] < 1 or size[1] < 1:
        raise ValueError(f"dvr: the film is {size[0]}x{size[1]} pixels; width and height must be >= 1")
    return film


class MaskedBlock:
    """An image block whose ``put`` takes only the active lanes (what Mitsuba's
    ``ADIntegrator._splat_to_block`` calls, for one part of a frame)."""

    def __init__(self, block, active):
        self.block, self.active = block, active

    def put(self, pos, values):
        self.block.put(pos, values, self.active)

    def channel_count(self):
        return self.block.channel_count()


def true_origin(sensor, ray):
    """Where a ``radiancemeter``'s rays really start: Mitsuba moves their origin 8.9e-5 world
    units (``math::RayEpsilon``, absolute) along the ray, which skips a scene of size 1e-6
    entirely; dvr builds its own primary rays and starts them at the sensor's position, so a
    radiancemeter measures at any world scale. (Perspective and orthographic cameras start at
    their ``near_clip`` plane, a parameter the user sets: kept.)"""
    origin = mi.Point3f(sensor.world_transform().translation())
    dr.eval(origin)                        # read from memory: another position, the same kernel
    return dr.gather(mi.Point3f, origin, dr.zeros(mi.UInt32, dr.width(ray.d)))


class DVRIntegrator(mi.ad.integrators.common.RBIntegrator):
    r"""
    .. _integrator-dvr:

    Direct volume rendering (:monosp:`dvr`)
    ---------------------------------------

    .. pluginparameters::

     * - step_size
       - |float|
       - Ray-marching step in world units (``adaptive``: the largest sub-step; ``split`` walks
         each segment whole with shading ``emission`` or ``phong``, where the step does not
         apply). (Default: half the smallest voxel edge of the scene's
         media, a quarter for ``adaptive``, a whole one for ``split``; for homogeneous media the
         bounding-shape diagonal / 512)
     * - compositing
       - |string|
       - ``front_to_back`` ('over', with early ray termination) or ``back_to_front`` ('under',
         from the background towards the eye). Both give the same image. (Default:
         ``front_to_back``)
     * - blend
       - |string|
       - What a ray's pixel is, VTK's blend modes: ``composite`` (the emission-absorption
         integral), or a projection of the data along the ray, ``maximum`` (maximum-intensity
         projection), ``minimum`` or ``average`` (the data's mean over the ray's length in the
         volume), whose pixel is the transfer function's colour of that value, the background
         where the ray meets no data; or ``isosurface``: the first crossing of one of the
         ``iso_values``, its colour the transfer function's at that value, lit by the Phong model
         from the data's gradient with shading ``phong``. These take one ``tfmedium``, ``riemann``
         (sampled, as the peers) or ``split`` (exact: each trilinear cell's cubic, its extremes,
         its integral, its first root); ``maximum`` and ``minimum`` are differentiable (the
         data's derivative at the extreme's point). Or ``additive``: the integral of the
         extinction along the ray, as an X-ray (any rule and medium, no early termination).
         (Default: ``composite``)
     * - window
       - |string|
       - ``"lo hi"``: a projection's pixel is the grey of its value through this window (lo
         black, hi white), and ``additive``'s the grey of its optical depth, instead of the
         transfer function's colour (the background times exp(-depth) for ``additive``).
         (Default: none)
     * - iso_values
       - |string|
       - The data values whose isosurface ``blend`` ``isosurface`` shows, ``"v1 v2 ..."``, inside
         the data's range. (Required with ``isosurface``)
     * - clip_planes
       - |string|
       - Planes that cut the media open, ``"px py pz nx ny nz; ..."`` in world space: a point on
         each and its normal, which points to the side kept (VTK's clipping planes). A ray's
         segment is cut where it meets a plane, exactly, for every rule and blend mode.
         (Default: none, as is an empty string)
     * - crop
       - |string|
       - A box that keeps part of each grid medium, ``"x0 y0 z0 x1 y1 z1"`` in fractions of the
         volume along its own axes (``0 0 0 1 1 1``: all of it), cut exactly as the planes are.
         (Default: none, as is an empty string)
     * - shading
       - |string|
       - Sample shading: ``emission`` (the classified colour is emitted; classical DVR),
         ``phong`` (the classical ambient + diffuse + specular (Phong) model with the scene's directional,
         point and spot lights and gradient normals) or ``single_scatter`` (physically based
         single scattering: albedo x phase x light x shadow transmittance; not differentiable).
         (Default: ``emission``)
     * - gradient
       - |string|
       - Normals for ``phong``: ``precomputed`` (central differences at the voxel centres,
         trilinearly interpolated; 16 bytes a voxel, the value beside its gradient, so that a
         sample reads both at once) or ``on_the_fly`` (central differences of the interpolated
         field at the sample: six more lookups, no memory). (Default: ``precomputed``)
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
       - How each step is integrated (:mod:`dvr_mi.rules.quadrature`): ``riemann`` (the classical Riemann
         sum, one sample per step), ``preintegrated`` (the exact emission-absorption integral of
         each step for data linear between its two samples: a 2-D table over the front and back
         values for full steps, exact integration for clipped ones; ``tfmedium`` and Mitsuba's
         media, RGB and monochromatic variants), ``adaptive`` (pre-integrated steps halved
         until an embedded error estimate meets ``tolerance``) or ``split`` (each trilinear
         cell split where the data crosses a control point, in float64: exact optical depth,
         emission by parts with Gauss-Legendre on panels an error bound counts, Phong's lighting
         and gradient opacity at those nodes; ``tfmedium`` and ``heterogeneous`` with a constant albedo, RGB and
         monochromatic variants). All but ``adaptive`` in adjoint passes (``preintegrated`` and
         ``split`` with shading ``emission`` and no gradient opacity). (Default: ``riemann``)
     * - tolerance
       - |float|
       - The relative error (of max(L, 1e-3), per channel) a ray may have: for ``adaptive`` an
         estimate, for ``split`` a bound on its quadrature (float32's output rounding, 3e-7,
         aside; with shading ``phong`` or gradient opacity an estimate). (Default: 1e-3)
     * - brick_aovs
       - |bool|
       - Add AOV channels ``T`` (the ray's transmittance) and ``t_entry`` (where it enters the
         scene's ``tfmedium`` brick), and for a projection its part of the ray (``vmax``,
         ``vmin``, ``total``, ``length``; ``additive``: ``tau``): what sort-last compositing
         needs (:mod:`dvr_mi.bricked` sets it; a brick's rays that miss its owned box are then
         not traced, unless ``background`` is on). (Default: |false|)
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
    (:func:`dvr_mi.rules.compositing.over_adjoint`; ``preintegrated`` and ``split`` replay the parts of
    each step, shading ``emission``); ``adaptive`` and ``single_scatter`` are not differentiable.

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
        views = {name: r.string(name, None) for name in ("clip_planes", "crop", "iso_values", "window")}
        self.blend = r.enum("blend", "composite", BLENDS)
        self.tolerance = r.float("tolerance", 1e-3, minimum=0.0, exclusive_minimum=True, maximum=0.5)
        r.finish()
        self._use_views(r, **views)
        if self.brick_aovs and self.compositing != "front_to_back":
            raise r.error("brick_aovs", "needs compositing 'front_to_back' (the transmittance T is the "
                                        "front-to-back march's), got compositing 'back_to_front'")
        self.rule = RULES[self.quadrature](self.tolerance)
        self.rule.configure(self.shading, grad_opacity is not None)
        self._sensor = None
        self._prepared = None
        #: What preparing a render builds that the next renders reuse (macrocells, gradients,
        #: tables: :class:`dvr_mi.core.stores.FrameStore`), for as long as this integrator lives.
        self.store = FrameStore()

    def _use_views(self, r, clip_planes, crop, iso_values, window):
        """The cuts (``clip_planes``, ``crop``), and what the blend mode reads (``iso_values``,
        ``window``), checked against the blend mode and the rule (``r``: the PropReader); a blank
        one is none (what a scene's empty ``<default>`` gives)."""
        iso_values, window = (None if v is None or not v.strip() else v for v in (iso_values, window))
        try:
            self.cuts = cuts_from(clip_planes, crop)
            self.iso_values = parse_iso_values(iso_values) if iso_values is not None else []
            self.window = parse_window(window) if window is not None else None
        except ValueError as e:                       # CutError too
            raise ParameterError(f"dvr: {e}") from None
        if (iso_values is None) == (self.blend == "isosurface"):
            raise r.error("iso_values", "is required with blend 'isosurface' ('v1 v2 ...', data values)"
                          if iso_values is None
                          else f"applies to blend 'isosurface', got blend '{self.blend}'")
        if window is not None and self.blend in ("composite", "isosurface"):
            raise r.error("window", f"applies to blends maximum, minimum, average and additive, got blend '{self.blend}'")
        if self.blend in DATA_BLENDS and self.quadrature not in PROJECTING_RULES:
            raise r.error("blend", f"'{self.blend}' takes quadrature 'riemann' (sampled) or 'split' (exact), "
                                   f"got quadrature '{self.quadrature}'")
        self.isos = KernelConstants(self.iso_values) if self.iso_values else None
        # the window read from memory, as the iso values: another one compiles nothing
        window = None if self.window is None else KernelConstants(list(self.window))
        #: The pixel of a blend mode other than ``composite`` (:class:`dvr_mi.render.projections.Projector`).
        self.projector = Projector(self.blend, None if window is None else (window[0], window[1]), self.isos,
                                   len(self.iso_values))

    def aov_names(self):
        bricks = ["T", "t_entry", *BRICK_FIELDS[self.blend]] if self.brick_aovs else []
        return (["steps"] if self.steps_aov else []) + bricks

    # -- per render ----------------------------------------------------------------------------
    def use_sensor(self, scene, sensor):
        """Remember the sensor of this render (its medium, a radiancemeter's true origin)."""
        self._sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        self.use_sensor(scene, sensor)
        check_film(self._sensor.film())
        return super().render(scene, sensor, seed, spp, develop, evaluate)

    def render_parts(self, scene, sensor=0, seed=0, spp=0, parts=None, progress=None):
        """The frame :meth:`render` gives, traced in parts of whole pixels (a part is a run of
        neighbouring lanes, so a band of pixel tiles), one kernel launch each, with
        ``progress(done, total, "tiles")`` called as each ends: a long frame reports how far it
        is. ``parts``: that many; None: :func:`part_count` of the frame, where the rest is
        traced in one launch as soon as the parts so far say it takes under
        :data:`REST_SECONDS` (a short frame pays for one part more, a long one reports all).

        Every part seeds the sampler for the whole frame and traces only its own lanes (the
        others are inactive from the start and put nothing into the image block), so each sample
        draws the numbers it draws in a single render and the image is :meth:`render`'s, bit for
        bit (``tests/test_integrator.py``); the parts reuse one kernel (their bounds are opaque).
        A part costs its tracing and the whole frame's ray set-up (seeds, camera rays): docs/speed.md
        (the command line) has what 8 parts cost. Worked numbers: 1024 x 1024 pixels at 4 spp are
        8 parts of 2^19 lanes."""
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        self.use_sensor(scene, sensor)
        film = check_film(sensor.film())
        with dr.suspend_grad(), self.prepared(self._prepared or self.prepare_context(scene, sensor)):
            sampler, spp = self.prepare(sensor=sensor, seed=seed, spp=spp, aovs=self.aov_names())
            traced = film.crop_size() + (2 * film.rfilter().border_size() if film.sample_border() else 0)
            n = int(traced[0]) * int(traced[1]) * spp
            count = part_count(n) if parts is None else max(1, int(parts))
            step = max(spp, -(-n // count // spp) * spp)        # whole pixels
            bounds = [(a, min(n, a + step)) for a in range(0, n, step)]
            block = film.create_block()
            block.set_coalesce(block.coalesce() and spp >= 4)
            done, start = 0, time.perf_counter()
            while done < len(bounds):
                last = done
                if parts is None and done and (time.perf_counter() - start) / done * (len(bounds) - done) < REST_SECONDS:
                    last = len(bounds) - 1                       # the rest in one launch
                if done:
                    sampler.seed(seed, n)
                self._trace_part(scene, sensor, sampler, block, n, bounds[done][0], bounds[last][1])
                done = last + 1
                if progress is not None:
                    progress(done, len(bounds), "tiles")
            film.put_block(block)
            return film.develop()

    def _trace_part(self, scene, sensor, sampler, block, n, a, b):
        """Trace the lanes [a, b) of a frame of ``n`` into ``block`` (and wait for them)."""
        lane = dr.arange(mi.UInt32, n)
        mine = (lane >= dr.opaque(mi.UInt32, a)) & (lane < dr.opaque(mi.UInt32, b))
        ray, weight, pos = self.sample_rays(scene, sensor, sampler)
        L, valid, aovs, _ = self.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray,
                                        depth=mi.UInt32(0), δL=None, δaovs=None, state_in=None, active=mine)
        mi.ad.integrators.common.ADIntegrator._splat_to_block(
            MaskedBlock(block, mine), sensor.film(), pos, value=L * weight, weight=1.0,
            alpha=dr.select(valid, mi.Float(1), mi.Float(0)), aovs=aovs, wavelengths=ray.wavelengths)
        del ray, weight, pos, L, valid, aovs
        dr.eval()
        dr.sync_thread()                         # launches are asynchronous: the part is done here

    def render_rectangle(self, scene, sensor, seed, rect):
        """The pixels of ``rect`` (row, column, height, width) of a one-sample frame of ``sensor``,
        (height, width, 3 + AOVs) float32 numpy: the radiance then :meth:`aov_names`, as
        :meth:`render` gives them there, bit for bit. Only the rectangle's rays are traced: the
        sampler is seeded and drawn for the whole frame (what a ray's pixel, lens and step jitter
        come from), and each of the rectangle's pixels takes its whole-frame lane's numbers
        (:func:`dvr_mi.render.pixels.frame_lane`). A brick of a sort-last frame traces so the pixels its
        box can cover (:mod:`dvr_mi.distributed.resident`). Needs a box filter, one sample a pixel."""
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        self.use_sensor(scene, sensor)
        film = check_film(sensor.film())
        if not film.rfilter().is_box_filter() or sensor.sampler().sample_count() != 1:
            raise ValueError("dvr: a rectangle of a frame renders with a box filter at one sample a pixel")
        width, height = (int(v) for v in film.crop_size())
        row, col, h, w = (int(v) for v in rect)
        channels = 3 + len(self.aov_names())
        if h <= 0 or w <= 0:
            return np.zeros((max(h, 0), max(w, 0), channels), np.float32)
        with dr.suspend_grad(), self.prepared(self._prepared or self.prepare_context(scene, sensor)):
            sampler, _ = self.prepare(sensor=sensor, seed=seed, spp=1, aovs=self.aov_names())
            ray, weight, _ = self.sample_rays(scene, sensor, sampler)
            ray = mi.Ray3f(ray)
            u = sampler.next_1d() if self.jitter else mi.Float(0.0)
            dr.eval(ray, weight, u)
            # the rectangle's own tiles; its place and size opaque, so that every rectangle (a
            # camera move, another brick) reuses one kernel
            o = [dr.opaque(mi.UInt32, v) for v in (w, h, col, row, width, height)]
            mine = tiled_pixels(dr.arange(mi.UInt32, w * h), o[0], o[1])
            lane = frame_lane(mine.x + o[2], mine.y + o[3], o[4], o[5])
            ray = mi.Ray3f(dr.gather(mi.Point3f, ray.o, lane), dr.gather(mi.Vector3f, ray.d, lane),
                           dr.gather(mi.Float, ray.maxt, lane), dr.gather(mi.Float, ray.time, lane),
                           dr.gather(type(ray.wavelengths), ray.wavelengths, lane))
            L, _, aovs, _ = self.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray, δL=None,
                                        state_in=None, active=mi.Bool(True), jitter=dr.gather(mi.Float, u, lane))
            L = L * dr.gather(type(weight), weight, lane)
            dr.eval(L, aovs, mine)                                           # one kernel
            values = np.stack([np.broadcast_to(np.array(c, np.float32), (w * h,))      # a constant is one value
                               for c in (L[0], L[1], L[2], *aovs)], axis=-1)
            img = np.empty((h, w, channels), np.float32)
            img[np.array(mine.y), np.array(mine.x)] = values
            return img

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        self.use_sensor(scene, sensor)
        return super().render_forward(scene, params, sensor, seed, spp)

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        self.use_sensor(scene, sensor)
        return super().render_backward(scene, params, grad_in, sensor, seed, spp)

    def prepare_context(self, scene, sensor=None, adjoint=None) -> RenderContext:
        """What a render needs (:func:`dvr_mi.render.context.prepare_context`); ``adjoint``: the
        dr.ADMode of an adjoint pass."""
        return prepare_context(self, scene, sensor, adjoint)

    @contextlib.contextmanager
    def prepared(self, ctx):
        """Primal renders within this block use ``ctx`` (from :meth:`prepare_context`) instead of
        preparing their own: a frozen frame (:mod:`dvr_mi.render.frozen`) prepares on the host first."""
        self._prepared = ctx
        try:
            yield ctx
        finally:
            self._prepared = None

    def sample_rays(self, scene, sensor, sampler):
        """Mitsuba's primary rays (as ``RBIntegrator.sample_rays``: a pixel's samples are
        neighbouring lanes), with the pixels in tiles (:func:`dvr_mi.render.pixels.tiled_pixels`) rather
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

    def check_differentiable(self):
        """An adjoint pass needs a blend mode, a rule and a shading mode with an adjoint."""
        if self.blend in DIFFERENTIABLE_PROJECTIONS:
            return
        if self.blend != "composite":
            raise NotImplementedError(f"dvr: blend '{self.blend}' is not differentiable (it has no adjoint pass); "
                                      "gradients: blend 'composite', 'maximum' or 'minimum'")
        if not self.rule.differentiable:
            raise NotImplementedError(
                f"dvr: quadrature '{self.quadrature}' is not differentiable (its sub-steps, chosen "
                "from an error estimate, have no adjoint pass); use quadrature 'riemann', "
                "'preintegrated' or 'split' for gradients")
        replays = {"split": "each piece's emission by parts, not the shading at its quadrature nodes",
                   "preintegrated": "each step's exact integral, not the shading at its midpoint"}
        if self.quadrature in replays and (self.shading != "emission" or self.shading_params.gradient_opacity):
            raise NotImplementedError(
                f"dvr: quadrature '{self.quadrature}' is differentiable with shading 'emission' and no gradient "
                f"opacity only, got '{self.shading}'{' with gradient opacity' if self.shading_params.gradient_opacity else ''} "
                f"(its adjoint replays {replays[self.quadrature]}); use quadrature 'riemann' for shaded gradients")
        if self.shading == "single_scatter":
            raise NotImplementedError(
                "dvr: shading 'single_scatter' is not differentiable (its shadow rays have no "
                "adjoint pass); use shading 'emission' or 'phong' for gradients")

    def sample(self, mode, scene, sampler, ray, δL, state_in, active, **kwargs):
        """Primal: the pixel radiance (front to back: the walk marches 'over' and adds T I0;
        back to front: a first walk finds where each ray ends and its background, a second
        composites 'under' from there). Forward / Backward (Mitsuba's RB pattern: a primal pass,
        then this one with the primal radiance as ``state_in``): the front-to-back march
        replayed, whichever compositing order rendered the primal (both give the same image, so
        the same gradient)."""
        primal = mode == dr.ADMode.Primal
        if not primal:
            self.check_differentiable()
        if primal and self._prepared is not None:
            ctx = self._prepared
        else:
            ctx = self.prepare_context(scene, self._sensor, adjoint=None if primal else mode)
        ray = mi.Ray3f(dr.detach(ray))
        active = mi.Bool(active)
        jitter = kwargs.get("jitter")                  # drawn already (render_rectangle), else now
        inputs = RayInputs(sampler, jitter if jitter is not None else
                           sampler.next_1d(active) if self.jitter else mi.Float(0.0))
        if ctx.bricked and not self.background:
            active &= meets_owned(ctx.media, ray)      # after the draws: the same jitter as a whole render
        if not primal:
            inputs.primal = mi.Spectrum(state_in)
            adjoint = Pass(mode, mi.Spectrum(δL if δL is not None else 0.0))
            if self.blend != "composite":
                return self.projector.adjoint(ctx, ray, inputs, active, adjoint), active, [], mi.Spectrum(state_in)
            end = walks.front_to_back(ctx, ray, inputs, active, True, adjoint, L=mi.Spectrum(state_in))
            return end.acc.δL, active, [], mi.Spectrum(state_in)
        if self.blend != "composite":
            L, tau, fields = self.projector.pixel(ctx, ray, inputs, active)
            aovs = [mi.Float(0.0)] if self.steps_aov else []
            if dr.hint(self.brick_aovs, mode="scalar"):
                aovs += brick_aovs(ctx.media, ctx.bricked, ray, tau) + fields
            return L, active, aovs, L
        if ctx.rule.pilot is not None:
            inputs.pilot = walks.pilot_radiance(ctx, ray, inputs, active)
        aovs = []
        if self.compositing == "front_to_back":
            end = walks.front_to_back(ctx, ray, inputs, active, march=True)
            L, steps = end.acc.L + dr.exp(-end.acc.tau) * end.I0, end.acc.steps
            if dr.hint(self.brick_aovs, mode="scalar"):
                aovs = brick_aovs(ctx.media, ctx.bricked, ray, end.acc.tau)
        else:
            end = walks.front_to_back(ctx, ray, inputs, active, march=False)
            # Two kernels, so that each calls Shape::compute_surface_interaction from one place
            # (two call sites in one kernel can make Dr.Jit 1.5.0 abort, see walks.next_boundary).
            dr.eval(end.I0, end.t_end, end.medium, inputs.u)
            composited = walks.back_to_front(ctx, ray, inputs, end, active)
            L, steps = composited.L, composited.steps
        return L, active, ([mi.Float(steps)] if self.steps_aov else []) + aovs, L

    def to_string(self):
        return (f"DVRIntegrator[step_size={self.step_size}, compositing={self.compositing}, "
                f"shading={self.shading}, termination={self.termination}, jitter={self.jitter}]")


mi.register_integrator("dvr", lambda props, cls=DVRIntegrator: cls(props))
