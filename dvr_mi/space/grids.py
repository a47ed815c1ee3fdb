"""Where a Mitsuba grid volume sits in the world: the map from world space into its unit cube.

Mitsuba 3.9.1 keeps a ``gridvolume``'s ``to_world`` to itself: Python sees its data tensor,
``bbox()`` (the world-space axis-aligned bounding box, exact in float32) and ``resolution()``,
and its string form, which prints the world-to-local matrix to six significant digits. So:

* an axis-aligned grid (the printed linear part is diagonal: zeros print as ``0`` exactly) maps
  its bounding box onto the unit cube, which is exact;
* a rotated or sheared grid takes the printed matrix (relative error <= 5e-6: a 256^3 grid's
  sample positions move by at most 1e-3 voxel, inside the one-voxel border of the macrocells'
  data ranges, so skipping stays conservative; shading normals move by the same 5e-6).

What reads the grid through these maps (macrocells, precomputed gradients, the default step)
then agrees with where Mitsuba itself evaluates the grid, whatever the placement. Mitsuba's media
are empty outside the grid's bounding box (``Medium::intersect_aabb`` clips every ray to it) and
clamp to the edge values inside it, which the integrator follows by clipping to that box.
"""
from __future__ import annotations

import re

import numpy as np
import drjit as dr
import mitsuba as mi

_MATRIX = re.compile(r"to_local\s*=\s*Transform\[\s*matrix=\[(.*?)\]\],", re.S)
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf|nan")


def box_transform(lo, hi):
    """world -> unit cube of an axis-aligned box.

    >>> box_transform([-1, 0, 2], [1, 4, 3]) @ mi.ScalarPoint3f(0, 1, 2.5)
    [0.5, 0.25, 0.5]
    """
    ext = [max(h - l, 1e-30) for l, h in zip(lo, hi)]
    return mi.ScalarTransform4f().scale([1.0 / e for e in ext]).translate([-l for l in lo])


def printed_to_local(volume):
    """The 4x4 world-to-local matrix of a Mitsuba volume, as its string form prints it (six
    significant digits), or None where the text has no such matrix."""
    m = _MATRIX.search(str(volume))
    if m is None:
        return None
    values = [float(x) for x in _NUMBER.findall(m.group(1))]
    if len(values) != 16 or not np.all(np.isfinite(values)):
        return None
    return np.array(values, np.float64).reshape(4, 4)


def _placement(volume):
    """(lo, hi, printed world-to-local matrix or None where the grid is axis-aligned)."""
    bb = volume.bbox()
    lo, hi = [float(bb.min[i]) for i in range(3)], [float(bb.max[i]) for i in range(3)]
    m = printed_to_local(volume)
    if m is None or np.count_nonzero(m[:3, :3] - np.diag(np.diag(m[:3, :3]))) == 0:
        return lo, hi, None
    return lo, hi, m


def world_to_unit(volume):
    """ScalarTransform4f from world space into the unit cube of a Mitsuba grid volume (see the
    module docstring for how exact it is)."""
    lo, hi, m = _placement(volume)
    return box_transform(lo, hi) if m is None else mi.ScalarTransform4f(m.tolist())


def box_to_unit64(lo, hi, to_world=None):
    """float64 4x4 world -> unit cube of the box [lo, hi] placed by ``to_world`` (a
    ScalarTransform4f, or None): the float64 inverse of the composed unit-to-world matrix.

    >>> box_to_unit64([-1, -1, -1], [1, 1, 1])[:3, 3].tolist()
    [0.5, 0.5, 0.5]
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    box = np.eye(4)
    box[:3, :3], box[:3, 3] = np.diag(np.maximum(hi - lo, 1e-30)), lo
    return np.linalg.inv(box if to_world is None else np.array(to_world.matrix, np.float64) @ box)


def world_to_unit64(volume):
    """:func:`world_to_unit` as a float64 4x4 array: an axis-aligned grid's bounding box (its
    float32 corners) mapped onto the unit cube in float64, no rounding of a float32 inverse.

    Worked numbers: a grid over [-1, 1]^3 has the translation [0.5, 0.5, 0.5] (as
    :func:`box_to_unit64` of its box)."""
    lo, hi, m = _placement(volume)
    return box_to_unit64(lo, hi) if m is None else m


def voxel_size(world_to_unit_transform, resolution):
    """World length of a voxel's edge along each of the grid's axes (x, y, z), for a grid of
    ``resolution`` (X, Y, Z) voxels placed by ``world_to_unit_transform``.

    >>> voxel_size(box_transform([0, 0, 0], [2, 1, 1]), (4, 2, 10))
    [0.5, 0.5, 0.1]
    """
    lin = np.linalg.inv(np.array(world_to_unit_transform.matrix, np.float64)[:3, :3])
    return [float(np.linalg.norm(lin[:, i])) / resolution[i] for i in range(3)]


def grid_volume_of(medium, suffix="sigma_t.data"):
    """(volume object, its (Z, Y, X, C) data tensor) of the grid a medium's parameter names
    (``sigma_t`` of ``heterogeneous``), or (None, None) for a medium without one."""
    params = mi.traverse(medium)
    for key in params.keys():
        if key.endswith(suffix):
            tensor = params[key]
            node = next((x for x in params.properties[key] if isinstance(x, mi.Volume)), None)
            if node is not None and len(tensor.shape) == 4:
                return node, tensor
    return None, None


def texels(u, n):
    """(lower texel, upper texel, weight of the upper) of linear interpolation at coordinates u
    in [0, 1] over n cell-centred texels, clamped at the ends (Dr.Jit's textures' convention).

    Worked numbers: n = 2 at u = 0.5 gives texels 0 and 1 with weight 0.5; at u = 0.1 both are
    texel 0 (clamped)."""
    x = dr.fma(u, mi.Float(n), -0.5)                    # texel centres at integers
    x0 = dr.floor(x)
    top = mi.Int32(n) - 1
    return (mi.UInt32(dr.clip(mi.Int32(x0), 0, top)), mi.UInt32(dr.clip(mi.Int32(x0) + 1, 0, top)), x - x0)


def trilinear(values, res, world_to_unit_transform, p, dtype=None, active=True, mode=dr.ReduceMode.Auto):
    """Trilinear interpolation of a flat (Z, Y, X, C) array at world points p, cell-centred with
    clamped borders (the convention of Mitsuba's ``gridvolume`` and ``mi.Texture3f``); ``dtype``
    the C-channel type (``mi.Float``, ``mi.Vector3f``), ``res`` the (X, Y, Z) resolution (ints or
    kernel-read UInt32s), ``mode`` the reduce mode of the gathers' reverse-mode scatters
    (``dr.ReduceMode.Expand``: per-thread copies instead of atomics).

    Worked numbers: two voxels [0, 1] along x over the unit cube give 0, 0.5, 1 at x = 0.25,
    0.5, 0.75, and 0 and 1 beyond them (clamped)."""
    dtype = dtype or mi.Float
    u = mi.Transform4f(world_to_unit_transform) @ mi.Point3f(p)
    lo, hi, w = zip(*[texels(u[i], res[i]) for i in range(3)])
    out = dtype(0.0)
    for corner in range(8):
        ix, iy, iz = [(hi if corner >> i & 1 else lo)[i] for i in range(3)]
        weight = mi.Float(1.0)
        for i in range(3):
            weight *= w[i] if corner >> i & 1 else 1.0 - w[i]
        idx = dr.fma(dr.fma(iz, mi.UInt32(res[1]), iy), mi.UInt32(res[0]), ix)
        out = dr.fma(weight, dr.gather(dtype, values, idx, active, mode=mode), out)
    return out


def next_plane(g0, gd, t, inv=None):
    """The ray parameter, after t, at which g0 + t gd (a ray in voxel coordinates: voxel
    centres at integers) next crosses a plane through voxel centres; inf for a ray parallel to
    every plane. In the lanes' own precision (float32 or float64). ``inv``: the 1 / gd of
    :func:`inverse_direction`, where a walk computed them once.

    Worked numbers: g0 = (-0.5, 0, 0), gd = (4, 0, 0) (4 voxels along x over the unit cube):
    after t = 0 the next plane is at 0.125, after t = 0.125 at 0.375, and after a t rounded to
    just below 0.125 (g = -1e-16 off the plane) at 0.375, not at t itself."""
    Real = type(t)
    # t on a plane but rounded to just before it: that plane is t itself, the next is one on
    # (else a walk from plane to plane stops twice at it, or, where t + the gap rounds to t,
    # never passes it along that axis)
    near = (1e-12 if Real is mi.Float64 else 1e-6) * (dr.abs(t) + 1.0)
    out = Real(dr.inf)
    inv = inverse_direction(gd) if inv is None else inv
    for i in range(3):
        g = dr.fma(gd[i], t, g0[i])
        up = gd[i] > 0.0
        target = dr.select(up, dr.floor(g) + 1.0, dr.ceil(g) - 1.0)
        ti = t + (target - g) * inv[i]
        ti = dr.select(ti > t + near, ti, t + (target + dr.select(up, 1.0, -1.0) - g) * inv[i])
        out = dr.minimum(out, dr.select((gd[i] != 0.0) & (ti > t), ti, dr.inf))
    return out


def inverse_direction(gd):
    """1 / gd per axis (inf along an axis the ray is parallel to), for :func:`next_plane`."""
    return [dr.select(d != 0.0, 1.0 / dr.select(d != 0.0, d, 1.0), dr.inf) for d in gd]


def next_cell_plane(world_to_unit_transform, res, ray, t):
    """The ray parameter, after t, at which ``ray`` next crosses a plane through voxel centres
    of a grid of resolution ``res`` (X, Y, Z) placed by ``world_to_unit_transform``: where the
    trilinear interpolant along the ray has a kink (between two such planes it is a cubic in t).
    inf for a ray parallel to every plane (:func:`next_plane`, in float32)."""
    W = mi.Transform4f(world_to_unit_transform)
    o, d = W @ mi.Point3f(ray.o), W @ mi.Vector3f(ray.d)
    n = [mi.Float(res[i]) for i in range(3)]
    return next_plane([dr.fma(o[i], n[i], -0.5) for i in range(3)], [d[i] * n[i] for i in range(3)], t)


def grid_frame(world_to_unit_matrix, res):
    """The 12 host floats (3 x 4, row-major) of the float64 map from world points to voxel
    coordinates g = res u - 1/2 (voxel centres at integers) of a grid of resolution ``res``
    (X, Y, Z) placed by a float64 4x4 world-to-unit matrix."""
    m = np.asarray(world_to_unit_matrix, np.float64)[:3] * np.asarray(res, np.float64)[:, None]
    m[:, 3] -= 0.5
    return [float(v) for v in m.ravel()]


def grid_ray(frame, ray):
    """(g0, gd): the ray in voxel coordinates, g(t) = g0 + t gd, in float64 (``frame``: the
    kernel constants of :func:`grid_frame`)."""
    o = [mi.Float64(ray.o[i]) for i in range(3)]
    d = [mi.Float64(ray.d[i]) for i in range(3)]
    g0 = [dr.fma(frame[4 * i], o[0], dr.fma(frame[4 * i + 1], o[1], dr.fma(frame[4 * i + 2], o[2], frame[4 * i + 3])))
          for i in range(3)]
    gd = [dr.fma(frame[4 * i], d[0], dr.fma(frame[4 * i + 1], d[1], frame[4 * i + 2] * d[2])) for i in range(3)]
    return g0, gd


def cell_base(g0, gd, t, end):
    """Per axis (Int32) the voxel coordinate below the stretch from t to end, floor(g) at its
    midpoint: the cell's lower corner before clamping (-1 in the half voxel before the first
    centre)."""
    mid = 0.5 * (t + end)
    return [mi.Int32(dr.floor(dr.fma(gd[i], mid, g0[i]))) for i in range(3)]


def cell_at(res, g0, gd, t, end):
    """(the 8 corners' indices in a flat (Z, Y, X) array of resolution ``res`` (X, Y, Z), corner
    (i, j, k) along (x, y, z) at 4 i + 2 j + k; the cell coordinates of g(t)) of the trilinear
    cell (corners at 8 voxel centres) that holds the ray from t to end; clamped at the grid's
    border as Mitsuba's ``gridvolume`` is (both corners of an axis outside the outer centres are
    the edge voxel).

    Worked numbers: 2 voxels along x, g(t) = 0.25 gives corners x = 0, 1 and coordinate 0.25;
    g(t) = -0.25 gives corners 0, 0 and coordinate 0.75."""
    base = cell_base(g0, gd, t, end)
    p, lo, hi = [], [], []
    for i in range(3):
        p.append(dr.fma(gd[i], t, g0[i]) - type(t)(base[i]))
        top = mi.Int32(res[i] - 1)
        lo.append(mi.UInt32(dr.clip(base[i], 0, top)))
        hi.append(mi.UInt32(dr.clip(base[i] + 1, 0, top)))
    index = []
    for i in (0, 1):
        for j in (0, 1):
            for k in (0, 1):
                ix, iy, iz = (hi[0] if i else lo[0]), (hi[1] if j else lo[1]), (hi[2] if k else lo[2])
                index.append(dr.fma(dr.fma(iz, mi.UInt32(res[1]), iy), mi.UInt32(res[0]), ix))
    return index, p


def corner_range(c):
    """(least, largest) of a cell's 8 corner values c[i][j][k]: the trilinear interpolant's
    range inside the cell.

    Worked numbers: corners 0..7 give (0, 7)."""
    flat = [c[i][j][k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    lo, hi = flat[0], flat[0]
    for v in flat[1:]:
        lo, hi = dr.minimum(lo, v), dr.maximum(hi, v)
    return lo, hi
