"""Cutting a volume open: ``dvr``'s ``clip_planes`` and ``crop`` (:class:`Cuts`). Each cut keeps
an interval of a ray's parameter, so a segment is cut exactly where it meets a plane or the crop
box (VTK's clipping planes and cropping box), never its samples masked; every rule integrates
the cut segment as it integrates any other.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ..core.constants import KernelConstants
from ..core.params import finite_numbers
from .geometry import ray_box


class CutError(ValueError):
    """A ``clip_planes`` or ``crop`` value that says no cut."""


def _numbers(text, name, what):
    values = finite_numbers(text)
    if values is None:
        raise CutError(f"parameter '{name}': {what} (finite numbers), got '{text}'")
    return values


def parse_planes(text) -> list:
    """The planes of ``clip_planes``: "px py pz nx ny nz; ..." (world space: a point on the plane
    and its normal, which points to the side kept), as [(point, unit normal)].

    Worked example: ``parse_planes("0 0 0.5 0 0 -2")`` is [((0, 0, 0.5), (0, 0, -1))]: the half
    z <= 0.5 is kept."""
    planes = []
    for k, part in enumerate(p for p in str(text).split(";") if p.strip()):
        what = "each plane is 'px py pz nx ny nz' (a point and the normal towards the side kept), planes separated by ';'"
        v = _numbers(part, "clip_planes", what)
        if len(v) != 6:
            raise CutError(f"parameter 'clip_planes': plane {k}: {what}, got '{part.strip()}'")
        norm = math.sqrt(sum(c * c for c in v[3:]))
        if norm == 0.0:
            raise CutError(f"parameter 'clip_planes': plane {k} has a zero normal ('{part.strip()}'); give the "
                           "direction towards the side kept")
        planes.append((tuple(v[:3]), tuple(c / norm for c in v[3:])))
    if not planes:
        raise CutError("parameter 'clip_planes': no plane given; 'px py pz nx ny nz', planes separated by ';'")
    return planes


def parse_crop(text) -> tuple:
    """The box of ``crop``: "x0 y0 z0 x1 y1 z1", fractions of the volume along its own axes (its
    unit cube: 0 0 0 1 1 1 keeps it all), as (lo, hi).

    Worked example: ``parse_crop("0 0 0 0.5 1 1")`` keeps the half of the volume at low x."""
    what = "'x0 y0 z0 x1 y1 z1', fractions of the volume along its axes, 0 <= x0 < x1 <= 1 and so on"
    v = _numbers(text, "crop", what)
    if len(v) != 6:
        raise CutError(f"parameter 'crop': {what}, got '{text}'")
    lo, hi = tuple(v[:3]), tuple(v[3:])
    if not all(0.0 <= a < b <= 1.0 for a, b in zip(lo, hi)):
        raise CutError(f"parameter 'crop': the box {lo} .. {hi} is empty, inverted or outside the volume; {what}")
    return lo, hi


def cuts_from(clip_planes=None, crop=None) -> "Cuts":
    """The :class:`Cuts` of the ``clip_planes`` and ``crop`` parameters' text (None or blank: none).

    Worked example: ``bool(cuts_from(None, " "))`` is False; ``cuts_from("0 0 0 1 0 0").count`` is 1."""
    return Cuts(parse_planes(clip_planes) if clip_planes and clip_planes.strip() else (),
                parse_crop(crop) if crop and crop.strip() else None)


class Cuts:
    """The planes (:func:`parse_planes`) and the crop box (:func:`parse_crop`, None: none) of a
    render, read from memory in the kernels (moving a plane or the box compiles nothing)."""

    def __init__(self, planes=(), crop=None):
        self.count, self.cropped = len(planes), crop is not None
        flat = [c for point, normal in planes for c in (*point, *normal)]
        box = [c for corner in crop for c in corner] if crop is not None else []
        self.values = KernelConstants(flat + box) if flat or box else None

    def __bool__(self):
        return self.count > 0 or self.cropped

    def plane(self, k):
        """(point, normal) of plane k, read from memory."""
        v = self.values
        return [v[6 * k + i] for i in range(3)], [v[6 * k + 3 + i] for i in range(3)]

    def crop_box(self):
        """(lo, hi) of the crop box in the unit cube, read from memory."""
        v, base = self.values, 6 * self.count
        return [v[base + i] for i in range(3)], [v[base + 3 + i] for i in range(3)]

    def contains(self, p, world_to_unit=None):
        """Lanes whose world point p every plane keeps and the crop box holds (in the medium's
        unit cube, ``world_to_unit``; None: not cropped): where a medium with these cuts may
        extinguish, as ``volpath`` reads it."""
        inside = mi.Bool(True)
        for k in range(self.count):
            p0, n = self.plane(k)
            inside &= dot([p[i] - p0[i] for i in range(3)], n) >= 0.0
        if self.cropped and world_to_unit is not None:
            lo, hi = self.crop_box()
            u = mi.Transform4f(world_to_unit) @ mi.Point3f(p)
            for i in range(3):
                inside &= (u[i] >= lo[i]) & (u[i] <= hi[i])
        return inside

    def kept(self, ray, a, b, world_to_unit=None):
        """[a, b] of ``ray`` cut to what every plane keeps, and to the crop box in the medium's
        unit cube (``world_to_unit``: its transform; None: a medium without a grid, not cropped).
        An interval cut away is empty (b = a)."""
        for k in range(self.count):
            p, n = self.plane(k)
            s0 = dot([ray.o[i] - p[i] for i in range(3)], n)
            sd = dot([ray.d[i] for i in range(3)], n)
            t = -s0 / dr.select(sd != 0.0, sd, 1.0)
            a = dr.select(sd > 0.0, dr.maximum(a, t), a)
            b = dr.select(sd < 0.0, dr.minimum(b, t), b)
            b = dr.select((sd == 0.0) & (s0 < 0.0), a, b)
        if self.cropped and world_to_unit is not None:
            m = mi.Transform4f(world_to_unit)
            o, d = m @ mi.Point3f(ray.o), m @ mi.Vector3f(ray.d)
            hit, t0, t1 = ray_box(o, d, *self.crop_box())
            a = dr.select(hit, dr.maximum(a, t0), a)
            b = dr.select(hit, dr.minimum(b, t1), a)
        return a, dr.maximum(a, b)


def dot(a, n):
    """a . n of two 3-vectors (lists of components), as two fused multiply-adds: the plane's signed
    distance of a point less its point, or a direction's rate along its normal."""
    return dr.fma(a[0], n[0], dr.fma(a[1], n[1], a[2] * n[2]))
