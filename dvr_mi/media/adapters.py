"""One interface to every medium a ``dvr`` render reads (:class:`MediumAdapter`), an adapter per
medium (:func:`adapter_for`; :class:`dvr_mi.media.scene_media.SceneMedia` holds one per medium
of the scene), each evaluating at a sample the extinction sigma_t and the colour c, and the
world-space gradient of its scalar field (for shading normals):

* ``tfmedium`` (any medium with ``eval_optics``): its own transfer-function lookup, inlined in
  the kernel, clipped to the volume's bounding box; gradient of its data field;
* any other Mitsuba medium (``homogeneous``, ``heterogeneous``): sigma_t from
  ``get_scattering_coefficients`` and c = its albedo sigma_s / sigma_t, clipped to the medium's
  ``intersect_aabb`` as Mitsuba's own integrators clip it (a grid placed inside, across or
  beyond its bounding shape); gradient of sigma_t (zero for homogeneous media).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
import drjit as dr
import mitsuba as mi

from .normals import GradientTexture, on_the_fly
from ..space.geometry import ray_box
from ..space.grids import grid_volume_of, next_cell_plane, voxel_size, world_to_unit
from ..space.skipping import MacrocellGrid, RangeGrid, cell_ranges, emptiness, empty_over_ranges
import warnings

#: Index of "no medium" (vacuum between media).
NO_MEDIUM = 0xFFFFFFFF

#: Relative widening of a macrocell's data range for the projections' skipping: a float32
#: trilinear sample lies within a few units in the last place (6e-8) of its corners' range.
RANGE_ROUND_OFF = 1e-6


def has_own_optics(medium) -> bool:
    return hasattr(medium, "eval_optics")


# -- adapters ---------------------------------------------------------------------------------

class MediumAdapter(Protocol):
    """What the integrator needs from one medium of the scene; :class:`dvr_mi.media.scene_media.SceneMedia` holds one
    adapter per medium (``TFAdapter`` for ``tfmedium``, ``MitsubaAdapter`` for Mitsuba's own
    media) and dispatches each lane to its medium's. Points and rays are in world space."""

    adjoint: object              # the dr.ADMode of an adjoint pass, None in a primal one
    medium: object               # the Mitsuba medium
    cuts: object                 # the medium's own clipping planes and crop box (dvr_mi.space.cuts.Cuts), or None
    #: The medium's classification, where a transfer function gives its extinction and colour
    #: (a ``tfmedium``: the medium itself, whose ``compiled``, ``tf_values`` and ``scale_param``
    #: the rules read); None where they are the medium's own data (Mitsuba's media).
    transfer_function: object
    grid: object                 # its macrocells (set by SceneMedia.prepare_skipping), or None

    def optics(self, p, wavelengths, active):
        """(sigma_t, colour) at points p."""

    def clip(self, ray, a, b):
        """[a, b] of the ray clipped to where the medium is not empty (its grid's box)."""

    def field(self, p, wavelengths, active):
        """The scalar the extinction is a function of (the data; sigma_t for Mitsuba's media)."""

    def owned(self, ray):
        """(hit, t0, t1): the stretch of the ray whose samples this medium owns (a brick's box)."""

    def owned_box(self):
        """The world box of the samples a brick owns; None for a whole medium."""

    def default_step(self) -> float:
        """The step the integrator takes by default in this medium (world units)."""

    def macrocells(self, block):
        """The skipping grid of ``block``^3 voxels (:class:`dvr_mi.space.skipping.MacrocellGrid`)."""

    def skipping_keeps_gradients(self) -> bool:
        """Whether skipped (empty) samples have no derivative in an adjoint pass."""

    def gradients(self):
        """The field's gradient (normals for shading)."""

    def next_kink(self, ray, t):
        """The next distance past t where the trilinear field along the ray has a kink (the
        planes through voxel centres; inf for a medium without a grid)."""

    def unit_frame(self):
        """The world-to-unit transform of the medium's volume (its unit cube, a brick's whole
        volume's: where ``crop`` is given); None for a medium without a grid."""


class _GridGradients:
    """Gradient of a scalar grid (a (Z, Y, X, 1) tensor + world_to_unit transform), both modes.

    The flat threshold and the precomputed texture are kept in the render's store
    (:class:`dvr_mi.core.stores.FrameStore`) by grid and data variable: the entry holds the data
    tensor itself, so its Dr.Jit variable cannot be recycled while kept, and new data (a new
    variable, e.g. after ``params.update()``) misses and is built anew."""

    def __init__(self, store, owner, data_tensor, world_to_unit, voxel, field):
        self.world_to_unit, self.voxel, self.field = world_to_unit, voxel, field
        self.data, self.attached = data_tensor, None

        def build():
            span = float((dr.max(data_tensor.array, axis=None) - dr.min(data_tensor.array, axis=None))[0]) \
                if dr.width(data_tensor.array) else 0.0
            # a new Python array holding the same Dr.Jit variable (traverse() gives a view of the
            # volume's member, which an update would overwrite in place)
            return {"tensor": type(data_tensor)(data_tensor), "texture": None,
                    # below this |gradient| a sample counts as flat: 1e-6 of the steepest possible
                    "floor": 1e-6 * span / max(min(voxel), 1e-300)}
        self.entry = store.get("gradients", (owner, data_tensor.array.index), build)
        self.floor = self.entry["floor"]

    def attach(self, mode):
        """For an adjoint pass (``mode``) over grad-enabled data: precomputed gradients built from
        the data with its derivatives (this render only, not cached), so that the normals carry
        them. In Forward mode their tangents are propagated now: the march's symbolic loop
        isolates its AD graph from edges made before it."""
        with dr.resume_grad():                   # adjoint passes run with gradients suspended
            if dr.grad_enabled(self.data.array):
                self.attached = GradientTexture(self.data, self.world_to_unit)
                if mode == dr.ADMode.Forward:
                    dr.forward_to(self.attached.values, flags=dr.ADFlag.ClearEdges)

    def precomputed(self):
        if self.attached is not None:
            return self.attached
        if self.entry["texture"] is None:
            self.entry["texture"] = GradientTexture(self.entry["tensor"], self.world_to_unit)
        return self.entry["texture"]

    def gradient(self, p, mode, active):
        if mode == "precomputed":
            return self.precomputed().eval(p, active)
        return on_the_fly(self.field, p, self.voxel, active)


class TFAdapter:
    def __init__(self, medium, shape, store):
        self.medium, self.store = medium, store
        self.transfer_function = medium
        self.cuts = medium.cuts
        self._grads = None
        #: the precomputed gradients' texels, where a primal pass's shading reads them: the data
        #: value is then read from them too (set by SceneMedia.prepare_gradients), else None
        self.texels = None
        self.grid = None               # macrocells, set by SceneMedia.prepare_skipping
        self.adjoint = None            # the dr.ADMode of an adjoint pass (set by SceneMedia)

    def skipping_keeps_gradients(self):
        """Empty cells (extinction 0 over an open range of data values) have zero derivatives
        with respect to the data, the scale and the colours, but not with respect to the
        extinction values of the transfer function's control points."""
        with dr.resume_grad():
            return not dr.grad_enabled(self.medium.tf_values.array)

    def optics(self, p, wavelengths, active):
        """(sigma_t, colour) at points p (:meth:`sample`)."""
        sigma, colour, _ = self.sample(p, wavelengths, active)
        return sigma, colour

    @dr.syntax
    def sample(self, p, wavelengths, active):
        """(sigma_t, colour, gradient) at points p: the medium's ``eval_optics``; with empty-space
        skipping and a transfer function read from its lookup table, the table is read only
        where the data value can have a non-zero extinction (a branch, per packet; not in adjoint
        passes, which use masks, and whose reverse-mode table lookups accumulate per thread). A
        transfer function in arithmetic (:meth:`dvr_mi.media.tfmedium.TFMedium.classify`) is
        evaluated at every sample: there the test and the branch cost what they save (measured
        in docs/speed.md). Where the shading reads precomputed
        gradients (``texels``), the data value and the gradient are read together, one
        packet of the texels a corner (``gradient``; else None): the same value, bit for bit."""
        if dr.hint((self.grid is None and self.texels is None) or self.adjoint is not None, mode="scalar"):
            sigma, colour = self.medium.eval_optics(p, wavelengths, active, expand=self.adjoint == dr.ADMode.Backward)
            return sigma, colour, None
        m = self.medium
        active = mi.Bool(active) & m.contains(p)
        g = None
        if dr.hint(self.texels is None, mode="scalar"):
            s = m.eval_data(p, active)
        else:
            g, s = self.texels.eval_with_value(p, active)
        if dr.hint(self.grid is None or m.knots is not None, mode="scalar"):
            sigma, colour = m.classify(s, wavelengths, active)
            return sigma, colour, g
        sigma, colour = mi.Spectrum(0.0), mi.Spectrum(0.0)
        if active & m.may_extinguish(s):
            sigma, colour = m.classify(s, wavelengths, active)
        return sigma, colour, g

    def clip(self, ray, a, b):
        hit, t0, t1 = self.medium.intersect_aabb(ray)
        return dr.maximum(a, t0), dr.select(hit, dr.minimum(b, t1), a)

    # -- pre-integrated segments: the data value at both ends of a step
    def field(self, p, wavelengths, active):
        return self.medium.eval_data(p, active), mi.Spectrum(0.0), mi.Spectrum(0.0)

    def next_kink(self, ray, t):
        m = self.medium
        return next_cell_plane(m.world_to_unit(), m.volume.resolution(), ray, t)

    def unit_frame(self):
        return self.medium.volume_to_unit()

    def owned_box(self):
        return self.medium.owned_box()

    def owned(self, ray):
        box = self.owned_box()
        if box is None:
            return mi.Bool(True), mi.Float(-dr.inf), mi.Float(dr.inf)
        return ray_box(ray.o, ray.d, box.min, box.max)

    def default_step(self):
        return 0.5 * self.medium.min_voxel_size()

    def gradients(self):
        if self._grads is None:
            m = self.medium
            self._grads = _GridGradients(self.store, m, m.data_tensor(), m.world_to_unit(), m.voxel_size(),
                                         lambda p, active: m.eval_data(p, active))
        return self._grads

    def cell_ranges(self, block):
        """The data range of each macrocell of ``block``^3 voxels (:func:`dvr_mi.space.skipping.cell_ranges`):
        of the data only, so a new transfer function reuses them (a kind of their own in the
        store: a run of edits must not push them out)."""
        m = self.medium
        tensor = m.data_tensor()
        return self.store.get("cell ranges", (m, tensor.array.index, block), lambda: cell_ranges(
            np.array(tensor.array).reshape(tensor.shape[:3]), block), hold=(tensor,))

    def macrocells(self, block):
        m = self.medium
        tensor = m.data_tensor()
        # by what decides the empty cells: an edit that keeps them keeps the grid
        key = (m, tensor.array.index, emptiness(m.compiled, m.scale_value), block)

        def build():
            lo, hi = self.cell_ranges(block)
            return MacrocellGrid(empty_over_ranges(m.compiled, lo, hi, m.scale_value),
                                 m.world_to_unit(), tensor.shape[2::-1], block)
        return self.store.get("macrocells", key, build, hold=(tensor,))

    def range_grid(self, block):
        """The macrocells of ``block``^3 voxels with their data ranges, what projections skip by
        (:class:`dvr_mi.space.skipping.RangeGrid`), each range widened by float32's
        interpolation round-off (a trilinear sample of 8 equal values may differ from them in
        its last bits)."""
        m = self.medium
        tensor = m.data_tensor()

        def build():
            lo, hi = self.cell_ranges(block)
            pad = RANGE_ROUND_OFF * np.maximum(np.abs(lo), np.abs(hi))
            return RangeGrid(lo - pad, hi + pad, m.world_to_unit(), tensor.shape[2::-1], block)
        return self.store.get("range grids", (m, tensor.array.index, block), build, hold=(tensor,))


def _warn_bad_extinction(tensor):
    """Count NaN, infinite and negative voxels of a heterogeneous medium's sigma_t grid and warn
    (once per grid and store: :meth:`MitsubaAdapter.__init__`): dvr treats them as 0 (empty)."""
    a = np.array(tensor.array, np.float32)
    bad = int(np.sum(~np.isfinite(a) | (a < 0)))
    if bad:
        msg = (f"dvr: {bad} of {a.size} voxels of a heterogeneous medium's sigma_t are NaN, "
               "infinite or negative; dvr treats them as 0 (empty)")
        warnings.warn(msg, RuntimeWarning, stacklevel=6)
        mi.Log(mi.LogLevel.Warn, msg)
    return bad


class MitsubaAdapter:
    """Mitsuba's own media. A ``heterogeneous`` medium is what Mitsuba makes of it: empty outside
    its grid's bounding box (every walk clips to ``intersect_aabb``, as ``Medium::sample_interaction``
    does), the clamped grid inside it; macrocells, gradients and the default step read the grid
    where it really sits (:mod:`dvr_mi.space.grids`), not the bounding shape."""

    def __init__(self, medium, shape, store):
        self.medium, self.shape, self.store = medium, shape, store
        self.transfer_function = None
        self.cuts = None
        self._grads = None
        self.grid = None               # macrocells, set by SceneMedia.prepare_skipping
        self.volume, self.tensor = (None, None) if medium.is_homogeneous() else grid_volume_of(medium)
        if self.tensor is not None:
            self.world_to_unit = world_to_unit(self.volume)
            self.resolution = self.tensor.shape[2::-1]                    # (X, Y, Z)
            self.voxel = voxel_size(self.world_to_unit, self.resolution)
        if self.tensor is not None:
            store.get("warned", (medium, self.tensor.array.index), lambda: _warn_bad_extinction(self.tensor),
                      hold=(self.tensor,))

    def skipping_keeps_gradients(self):
        """sigma_t = scale x grid: an empty cell's samples have a derivative with respect to the
        grid (not to the albedo)."""
        with dr.resume_grad():
            return self.tensor is None or not dr.grad_enabled(self.tensor.array)

    def optics(self, p, wavelengths, active):
        mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
        mei.p = p
        if wavelengths is not None:
            mei.wavelengths = wavelengths
        sigma_s, _, sigma_t = self.medium.get_scattering_coefficients(mei, active)
        ok = dr.isfinite(sigma_t) & (sigma_t > 0)        # NaN, inf or negative: empty
        colour = mi.Spectrum(dr.select(ok, sigma_s / sigma_t, 0.0))
        return mi.Spectrum(dr.select(ok, sigma_t, 0.0)), colour

    def clip(self, ray, a, b):
        hit, t0, t1 = self.medium.intersect_aabb(ray)      # homogeneous: [0, inf)
        return dr.maximum(a, t0), dr.select(hit, dr.minimum(b, t1), a)

    # -- pre-integrated segments: sigma_t and the albedo are the data, linear along a step
    def field(self, p, wavelengths, active):
        sigma, colour = self.optics(p, wavelengths, active)
        return mi.Float(0.0), sigma, colour

    def next_kink(self, ray, t):
        if self.tensor is None:
            return mi.Float(dr.inf)
        return next_cell_plane(self.world_to_unit, self.resolution, ray, t)

    def unit_frame(self):
        return None if self.tensor is None else self.world_to_unit

    @staticmethod
    def owned(ray):
        return mi.Bool(True), mi.Float(-dr.inf), mi.Float(dr.inf)

    @staticmethod
    def owned_box():
        return None

    def default_step(self):
        if self.tensor is None:
            bbox = self.shape.bbox() if self.shape is not None else None
            return None if bbox is None else float(dr.norm(bbox.extents())) / 512.0
        return 0.5 * min(self.voxel)

    def macrocells(self, block):
        if self.tensor is None:
            return None                          # homogeneous: nothing to skip
        tensor = self.tensor
        params = mi.traverse(self.medium)
        scale = float(params["scale"]) if "scale" in params.keys() else 1.0
        key = (self.medium, tensor.array.index, scale, block,
               tuple(np.array(self.world_to_unit.matrix, np.float64).ravel()))

        def build():
            _, hi = cell_ranges(np.array(tensor.array).reshape(tensor.shape[:3]), block)
            return MacrocellGrid(np.maximum(hi, 0.0) * scale <= 0.0, self.world_to_unit, self.resolution, block)
        return self.store.get("macrocells", key, build, hold=(tensor,))

    def gradients(self):
        if self._grads is None and self.tensor is not None:
            def field(p, active):
                return self.optics(p, None, active)[0][0]
            self._grads = _GridGradients(self.store, self.medium, self.tensor, self.world_to_unit, self.voxel, field)
        return self._grads          # None for homogeneous media: shading falls back


def adapter_for(medium, shape, store) -> MediumAdapter:
    """The adapter of ``medium`` (bounded by ``shape``, None for the sensor's medium; what it
    builds kept in ``store``, a :class:`dvr_mi.core.stores.FrameStore`): a ``tfmedium``'s own
    optics, else Mitsuba's medium interface."""
    return (TFAdapter if has_own_optics(medium) else MitsubaAdapter)(medium, shape, store)
