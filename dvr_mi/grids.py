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

    >>> box_transform([-1, 0, 2], [1, 4, 3]) @ mi.ScalarPoint3f(0, 1, 2.5)   # [0.5, 0.25, 0.5]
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


def world_to_unit(volume):
    """ScalarTransform4f from world space into the unit cube of a Mitsuba grid volume (see the
    module docstring for how exact it is)."""
    bb = volume.bbox()
    lo, hi = [float(bb.min[i]) for i in range(3)], [float(bb.max[i]) for i in range(3)]
    m = printed_to_local(volume)
    if m is None or np.count_nonzero(m[:3, :3] - np.diag(np.diag(m[:3, :3]))) == 0:
        return box_transform(lo, hi)
    return mi.ScalarTransform4f(m.tolist())


def voxel_size(world_to_unit_transform, resolution):
    """World length of a voxel's edge along each of the grid's axes (x, y, z), for a grid of
    ``resolution`` (X, Y, Z) voxels placed by ``world_to_unit_transform``.

    >>> voxel_size(box_transform([0, 0, 0], [2, 1, 1]), (4, 2, 10))    # [0.5, 0.5, 0.1]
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


def next_cell_plane(world_to_unit_transform, res, ray, t):
    """The ray parameter, after t, at which ``ray`` next crosses a plane through voxel centres
    of a grid of resolution ``res`` (X, Y, Z) placed by ``world_to_unit_transform``: where the
    trilinear interpolant along the ray has a kink (between two such planes it is a cubic in t).
    inf for a ray parallel to every plane.

    Worked numbers: 4 voxels along x over the unit cube (centres at 1/8, 3/8, ...), a ray along
    +x from x = 0: after t = 0 the next plane is at 0.125, after t = 0.125 at 0.375."""
    W = mi.Transform4f(world_to_unit_transform)
    o, d = W @ mi.Point3f(ray.o), W @ mi.Vector3f(ray.d)
    out = mi.Float(dr.inf)
    for i in range(3):
        n = mi.Float(res[i])
        g = dr.fma(dr.fma(d[i], t, o[i]), n, -0.5)              # voxel centres at integers
        dg = d[i] * n
        target = dr.select(dg > 0.0, dr.floor(g) + 1.0, dr.ceil(g) - 1.0)
        ti = dr.select(dg != 0.0, t + (target - g) / dr.select(dg != 0.0, dg, 1.0), dr.inf)
        out = dr.minimum(out, dr.select(ti > t, ti, dr.inf))
    return out
