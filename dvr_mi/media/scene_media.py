"""The media of a scene as a ``dvr`` render reads them (:class:`SceneMedia`): the distinct media
bounded by the scene's shapes (and the sensor's), a ``mi.MediumPtr`` from a ray hit mapped to
an index, and each lane's medium evaluated through its adapter (:mod:`dvr_mi.media.adapters`);
with one medium in the scene no per-sample dispatch is emitted."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ..core.constants import KernelConstants
from ..core.stores import FrameStore
from .adapters import MediumAdapter, NO_MEDIUM, adapter_for


# -- the scene's media ------------------------------------------------------------------------
class SceneMedia:
    def __init__(self, scene, sensor=None, adjoint=None, store=None, cuts=None):
        """``adjoint``: the dr.ADMode of an adjoint pass (None for a primal render); ``store``:
        where the adapters keep what they build for the next renders (the integrator's
        :class:`dvr_mi.core.stores.FrameStore`; None: a store for this render alone); ``cuts``:
        the render's clipping planes and crop box (:class:`dvr_mi.space.cuts.Cuts`; None: none)."""
        self.adjoint, self.cuts = adjoint, cuts
        self.store = FrameStore() if store is None else store
        #: What the render's quadrature rule prepared of each medium (:meth:`prepare_rule`), in
        #: the order of the adapters; read per lane through :meth:`each_prepared`.
        self.prepared = []
        self.media, shapes = [], []
        for shape in scene.shapes():
            for med in (shape.interior_medium(), shape.exterior_medium()):
                if med is not None and not any(med is m for m in self.media):
                    self.media.append(med)
                    shapes.append(shape)
        self.sensor_medium = sensor.get_medium() if sensor is not None else None
        if self.sensor_medium is not None and not any(self.sensor_medium is m for m in self.media):
            self.media.append(self.sensor_medium)
            shapes.append(None)
        self.adapters: list[MediumAdapter] = [adapter_for(m, s, self.store)
                                              for m, s in zip(self.media, shapes)]
        for adapter in self.adapters:
            adapter.adjoint = adjoint
        # pointers read from memory: a new scene of the same structure reuses the compiled kernel
        ids = KernelConstants([dr.reinterpret_array(mi.UInt32, mi.MediumPtr(m))[0] for m in self.media] or [0],
                              mi.UInt32)
        self.ptrs = [dr.reinterpret_array(mi.MediumPtr, ids[k]) for k in range(len(self.media))]

    def __len__(self):
        return len(self.media)

    @property
    def bricked(self) -> bool:
        """Some medium is a brick of a larger volume (it owns only part of its samples)."""
        return any(a.owned_box() is not None for a in self.adapters)

    def owned(self, idx, ray):
        """(hit, t0, t1): the stretch of each lane's ray whose samples its medium owns (a brick's
        box; the whole ray otherwise)."""
        return self.each_medium(idx, True, lambda ad, m: ad.owned(ray),
                                (mi.Bool(True), mi.Float(-dr.inf), mi.Float(dr.inf)))

    # -- index mapping -------------------------------------------------------------------------
    def index_of(self, ptr):
        """Index of each lane's medium pointer (NO_MEDIUM for null or unknown media)."""
        idx = mi.UInt32(NO_MEDIUM)
        for k, p in enumerate(self.ptrs):
            idx = dr.select(ptr == p, k, idx)
        return idx

    def grey_extinction(self) -> bool:
        """Every medium's extinction is the same in all channels (``tfmedium``; Mitsuba's own
        media report spectral extinction), so one Float carries the optical depth."""
        return all(not m.has_spectral_extinction() for m in self.media)

    def sensor_index(self):
        if self.sensor_medium is None:
            return mi.UInt32(NO_MEDIUM)
        return mi.UInt32(next(k for k, m in enumerate(self.media) if m is self.sensor_medium))

    # -- per segment / per sample ---------------------------------------------------------------
    def each_medium(self, idx, active, fn, zero, over=None):
        """The tuple fn(adapter, mask) for the lanes of each medium, merged (``zero`` where no
        medium is; no dispatch with one medium); ``over``: a list, one entry per medium, that fn
        takes in place of the adapter."""
        entries = self.adapters if over is None else over
        if len(entries) == 1:
            return fn(entries[0], active)
        out = zero
        for k, entry in enumerate(entries):
            sel = active & (idx == k)
            out = tuple(dr.select(sel, v, o) for v, o in zip(fn(entry, sel), out))
        return out

    def prepare_rule(self, rule, dx):
        """Build, before tracing, what the quadrature ``rule`` reads of each medium at the step
        dx (its ``prepare``), and keep it for :meth:`each_prepared`."""
        self.prepared = rule.prepare(self, dx)

    def each_prepared(self, idx, active, fn, zero):
        """The tuple fn(prepared, mask) for the lanes of each medium, ``prepared`` what the
        render's rule built of it (``prepared``; :mod:`dvr_mi.rules.quadrature`)."""
        return self.each_medium(idx, active, fn, zero, self.prepared)

    def clip(self, idx, ray, a, b):
        """Clip the segment [a, b] of each lane to where its medium can be non-zero, and cut
        it where the render's and the medium's own planes and crop box cut it (exactly:
        :mod:`dvr_mi.space.cuts`)."""
        for k, adapter in enumerate(self.adapters):
            a2, b2 = adapter.clip(ray, a, b)
            for cuts in (self.cuts, adapter.cuts):
                if cuts:
                    a2, b2 = cuts.kept(ray, a2, b2, adapter.unit_frame())
            sel = idx == k
            a, b = dr.select(sel, a2, a), dr.select(sel, b2, b)
        return a, b

    def eval(self, idx, p, wavelengths, active):
        """(sigma_t, colour) as ``mi.Spectrum`` at world points p of lanes whose medium is idx."""
        return self.each_medium(idx, active, lambda ad, m: ad.optics(p, wavelengths, m),
                                (mi.Spectrum(0.0), mi.Spectrum(0.0)))

    @property
    def texels_everywhere(self):
        """Whether every medium reads its data from precomputed gradient texels (set up by
        :meth:`prepare_gradients`): samples then come with their gradients."""
        return all(getattr(a, "texels", None) is not None for a in self.adapters)

    def eval_with_gradient(self, idx, p, wavelengths, active):
        """(sigma_t, colour, gradient): :meth:`eval`, and where every medium reads its data from
        precomputed gradient texels (:meth:`prepare_gradients`) the field's gradient and its flat
        threshold, read with the data (as :meth:`gradient` gives them); else None."""
        if not self.texels_everywhere:
            return (*self.eval(idx, p, wavelengths, active), None)
        sigma, colour, g, floor = self.each_medium(
            idx, active, lambda ad, m: (*ad.sample(p, wavelengths, m), mi.Float(ad.gradients().floor)),
            (mi.Spectrum(0.0), mi.Spectrum(0.0), mi.Vector3f(0.0), mi.Float(1.0)))
        return sigma, colour, (g, floor)

    # -- pre-integrated steps ------------------------------------------------------------------
    @staticmethod
    def no_field():
        """A step end with no sample: (data value, sigma_t, colour)."""
        return mi.Float(0.0), mi.Spectrum(0.0), mi.Spectrum(0.0)

    def field(self, idx, p, wavelengths, active):
        """What a pre-integrated step needs at one of its ends: (the data value of a
        ``tfmedium``, sigma_t and colour of a Mitsuba medium)."""
        return self.each_medium(idx, active, lambda ad, m: ad.field(p, wavelengths, m), self.no_field())

    def prepare_skipping(self, block):
        """Build each medium's macrocell grid (before tracing); True if any medium has one. In
        an adjoint pass only where skipping leaves out no sample with a derivative
        (:meth:`dvr_mi.media.adapters.MediumAdapter.skipping_keeps_gradients` of every medium), else none."""
        if self.adjoint is not None and not all(a.skipping_keeps_gradients() for a in self.adapters):
            return False
        for adapter in self.adapters:
            adapter.grid = adapter.macrocells(block)
        return any(a.grid is not None for a in self.adapters)

    def unit_rays(self, idx, ray):
        """Each lane's ray in the unit cube of its medium's macrocell grid (before a march)."""
        def fn(adapter, m):
            if adapter.grid is None:
                return mi.Point3f(0.0), mi.Vector3f(0.0)
            return adapter.grid.unit_ray(ray)
        return self.each_medium(idx, True, fn, (mi.Point3f(0.0), mi.Vector3f(0.0)))

    def empty_exit(self, idx, unit_ray, t, active):
        """(empty, t_exit) of the macrocell at ray parameter t in each lane's medium (see
        :mod:`dvr_mi.space.skipping`; ``unit_ray`` from :meth:`unit_rays`); never empty for media
        without macrocells."""
        def fn(adapter, m):
            if adapter.grid is None:
                return mi.Bool(False), mi.Float(dr.inf)
            return adapter.grid.empty_exit(unit_ray, t, m)
        return self.each_medium(idx, active, fn, (mi.Bool(False), mi.Float(dr.inf)))

    def prepare_gradients(self, mode):
        """Build what gradients need (flat thresholds, precomputed textures) now, before any
        kernel is traced: data created while a symbolic loop is recorded would not outlive it.
        In an adjoint pass precomputed gradients of grad-enabled data are built attached to it;
        in a primal pass a ``tfmedium`` reads its data values from the precomputed texels
        (the adapter's ``texels``)."""
        for adapter in self.adapters:
            g = adapter.gradients()
            if g is not None and mode == "precomputed":
                if self.adjoint is not None:
                    g.attach(self.adjoint)
                texels = g.precomputed()
                if self.adjoint is None and hasattr(adapter, "texels"):
                    adapter.texels = texels

    def gradient(self, idx, p, mode, active):
        """(world-space gradient of the medium's scalar field, |gradient| below which it counts
        as zero) at world points p; zero gradient for media without a field. Call
        :meth:`prepare_gradients` first."""
        def fn(adapter, m):
            g = adapter.gradients()
            if g is None:
                return mi.Vector3f(0.0), mi.Float(1.0)
            return g.gradient(p, mode, m), mi.Float(g.floor)
        return self.each_medium(idx, active, fn, (mi.Vector3f(0.0), mi.Float(1.0)))

    # -- scene-level facts for the step size ---------------------------------------------------
    def default_step(self) -> float:
        """Half the smallest voxel edge over all media; bbox diagonal / 512 for homogeneous ones."""
        steps = [a.default_step() for a in self.adapters]
        steps = [s for s in steps if s is not None and math.isfinite(s) and s > 0]
        return min(steps) if steps else math.inf
