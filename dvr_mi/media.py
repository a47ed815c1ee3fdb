"""What the ``dvr`` integrator needs from the media of a scene, gathered once per render.

:class:`SceneMedia` lists the distinct media bounded by the scene's shapes (and the sensor's),
maps a ``mi.MediumPtr`` from a ray hit to an index, and evaluates, at a sample, the extinction
sigma_t and the colour c of the medium with that index:

* ``tfmedium`` (and any medium with an ``eval_optics(p, wavelengths, active)`` method): its own
  transfer-function lookup, inlined in the kernel, clipped to the volume's bounding box;
* any other Mitsuba medium (``homogeneous``, ``heterogeneous``): sigma_t from
  ``get_scattering_coefficients`` and c = its albedo sigma_s / sigma_t.

With one medium in the scene no per-sample dispatch is emitted.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

#: Index of "no medium" (vacuum between media).
NO_MEDIUM = 0xFFFFFFFF


def has_own_optics(medium) -> bool:
    return hasattr(medium, "eval_optics")


class SceneMedia:
    def __init__(self, scene, sensor=None):
        self.media = []
        self.bounding_shapes = []
        for shape in scene.shapes():
            for med in (shape.interior_medium(), shape.exterior_medium()):
                if med is not None and not any(med is m for m in self.media):
                    self.media.append(med)
                    self.bounding_shapes.append(shape)
        self.sensor_medium = sensor.get_medium() if sensor is not None else None
        if self.sensor_medium is not None and not any(self.sensor_medium is m for m in self.media):
            self.media.append(self.sensor_medium)
            self.bounding_shapes.append(None)
        self.ptrs = [mi.MediumPtr(m) for m in self.media]

    def __len__(self):
        return len(self.media)

    # -- index mapping -------------------------------------------------------------------------
    def index_of(self, ptr):
        """Index of each lane's medium pointer (NO_MEDIUM for null or unknown media)."""
        idx = mi.UInt32(NO_MEDIUM)
        for k, p in enumerate(self.ptrs):
            idx = dr.select(ptr == p, k, idx)
        return idx

    def sensor_index(self):
        if self.sensor_medium is None:
            return mi.UInt32(NO_MEDIUM)
        return mi.UInt32(next(k for k, m in enumerate(self.media) if m is self.sensor_medium))

    # -- per segment / per sample ---------------------------------------------------------------
    def clip(self, idx, ray, a, b):
        """Clip the segment [a, b] of each lane to where its medium can be non-zero."""
        for k, med in enumerate(self.media):
            if has_own_optics(med):
                hit, t0, t1 = med.intersect_aabb(ray)
                sel = idx == k
                a = dr.select(sel, dr.maximum(a, t0), a)
                b = dr.select(sel, dr.select(hit, dr.minimum(b, t1), a), b)
        return a, b

    def eval(self, idx, p, wavelengths, active):
        """(sigma_t, colour) as ``mi.Spectrum`` at world points p of lanes whose medium is idx."""
        if len(self.media) == 1:
            return _optics(self.media[0], p, wavelengths, active)
        sigma, colour = mi.Spectrum(0.0), mi.Spectrum(0.0)
        for k, med in enumerate(self.media):
            sel = active & (idx == k)
            s_k, c_k = _optics(med, p, wavelengths, sel)
            sigma = dr.select(sel, s_k, sigma)
            colour = dr.select(sel, c_k, colour)
        return sigma, colour

    # -- scene-level facts for the step size ---------------------------------------------------
    def default_step(self) -> float:
        """Half the smallest voxel edge over all media; bbox diagonal / 512 for homogeneous ones."""
        steps = [_default_step(m, s) for m, s in zip(self.media, self.bounding_shapes)]
        steps = [s for s in steps if s is not None and math.isfinite(s) and s > 0]
        return min(steps) if steps else math.inf


def _optics(medium, p, wavelengths, active):
    if has_own_optics(medium):
        return medium.eval_optics(p, wavelengths, active)
    mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
    mei.p = p
    mei.wavelengths = wavelengths
    sigma_s, _, sigma_t = medium.get_scattering_coefficients(mei, active)
    colour = dr.select(sigma_t > 0, sigma_s / sigma_t, 0.0)
    return sigma_t, colour


def _default_step(medium, shape):
    if has_own_optics(medium):
        return 0.5 * medium.min_voxel_size()
    bbox = shape.bbox() if shape is not None else None
    if medium.is_homogeneous():
        return None if bbox is None else float(dr.norm(bbox.extents())) / 512.0
    res = _grid_resolution(medium)
    extents = _volume_extents(medium, bbox)
    if res is None or extents is None:
        return None if bbox is None else float(dr.norm(bbox.extents())) / 512.0
    return 0.5 * min(e / n for e, n in zip(extents, res))


def _grid_resolution(medium):
    """(X, Y, Z) resolution of a heterogeneous medium's sigma_t grid, from its parameters."""
    for key, value in mi.traverse(medium).items():
        if key.endswith("sigma_t.data") and len(value.shape) == 4:
            z, y, x, _ = value.shape
            return x, y, z
    return None


def _volume_extents(medium, bbox):
    """Extents of a heterogeneous medium's volume along x, y, z, by intersecting axis rays with
    its bounding box (``intersect_aabb``) through the centre of the bounding shape."""
    if bbox is None:
        return None
    c = bbox.center()
    far = float(dr.norm(bbox.extents())) * 4 + 1.0
    out = []
    for axis in range(3):
        o = [c[0], c[1], c[2]]
        o[axis] -= far
        d = [0.0, 0.0, 0.0]
        d[axis] = 1.0
        hit, t0, t1 = medium.intersect_aabb(mi.Ray3f(mi.Point3f(o), mi.Vector3f(d)))
        if not hit[0] or not math.isfinite(t1[0] - t0[0]):
            return None
        out.append(float(t1[0] - t0[0]))
    return out
