"""Ray / axis-aligned box intersection (slab test) for any Mitsuba variant, and whether a mesh is
such a box.

``mi.BoundingBox3f.ray_intersect`` cannot be used in every variant: mono and spectral variants
share the rgb variant's ``BoundingBox3f`` type, whose ``ray_intersect`` then rejects their
``Ray3f``. This helper works on the ray's origin and direction only.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi


def box_corners(lo, hi):
    """(8, 3) float64: the corners of the box [lo, hi], corner c taking axis i's upper end where
    bit i of c is set.

    >>> box_corners([0, 0, 0], [1, 2, 3])[[0, 1, 6]].tolist()
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 3.0]]
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return np.array([[hi[i] if c >> i & 1 else lo[i] for i in range(3)] for c in range(8)])


def ray_box(o, d, lo, hi):
    """(hit, t0, t1): the ray o + t d is inside the box [lo, hi] for t in [t0, t1].

    Axis-parallel rays (d_i = 0) are inside the slab of axis i iff lo_i <= o_i <= hi_i. o and d
    are 3-vectors or lists of 3 lanes (float32 or float64).

    >>> # a ray from z = 4 towards -z through the cube [-1, 1]^3: hit, t0 = 3, t1 = 5
    """
    t0 = dr.full(type(o[0]), -dr.inf, dr.width(o[0]))
    t1 = dr.full(type(o[0]), dr.inf, dr.width(o[0]))
    for i in range(3):
        parallel = d[i] == 0
        inside = (o[i] >= lo[i]) & (o[i] <= hi[i])
        inv = dr.rcp(dr.select(parallel, 1.0, d[i]))
        ta = (lo[i] - o[i]) * inv
        tb = (hi[i] - o[i]) * inv
        near = dr.select(parallel, dr.select(inside, -dr.inf, dr.inf), dr.minimum(ta, tb))
        far = dr.select(parallel, dr.select(inside, dr.inf, -dr.inf), dr.maximum(ta, tb))
        t0 = dr.maximum(t0, near)
        t1 = dr.minimum(t1, far)
    return t1 >= t0, t0, t1


def box_of_mesh(positions, faces, rel=1e-6):
    """The axis-aligned box (lo, hi) whose surface the triangle mesh is (host arrays:
    positions (V, 3), faces (F, 3)), or None: every triangle lies in one face plane of the
    vertices' bounding box and the triangles of each face plane cover exactly its area (a
    closed box, as Mitsuba's ``cube`` shape under a scale and translation; a rotated cube or
    any other mesh gives None).

    Worked numbers: the 12 triangles of a unit cube give ((0, 0, 0), (1, 1, 1)); the same cube
    with one triangle missing gives None."""
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(p) == 0 or len(f) == 0:
        return None
    lo, hi = p.min(axis=0), p.max(axis=0)
    ext = hi - lo
    if np.any(ext <= 0):
        return None
    tol = rel * float(ext.max())
    tri = p[f]                                                      # (F, 3 vertices, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    covered = np.zeros((3, 2))
    placed = np.zeros(len(f), bool)
    for axis in range(3):
        for side, plane in enumerate((lo[axis], hi[axis])):
            on = np.all(np.abs(tri[:, :, axis] - plane) <= tol, axis=1) & ~placed
            covered[axis, side] = area[on].sum()
            placed |= on
    faces_area = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]])
    if not placed.all() or np.any(np.abs(covered - faces_area[:, None]) > rel * 10 * faces_area[:, None]):
        return None
    return tuple(lo.tolist()), tuple(hi.tolist())


def single_box(scene, sensor=None, store=None):
    """(lo, hi) where the scene is one axis-aligned box (:func:`box_of_mesh`) with a null BSDF
    holding a medium inside and nothing outside (the sensor outside it or in that medium), no
    emitter on it: then a ray's media are one slab test, no surface query. None otherwise.
    ``store``: a :class:`dvr_mi.core.stores.FrameStore` that keeps the box by mesh and vertex
    buffer (read from the device once per buffer); None: read now."""
    shapes = scene.shapes()
    if len(shapes) != 1:
        return None
    shape = shapes[0]
    if (not shape.is_mesh() or shape.emitter() is not None or shape.interior_medium() is None
            or shape.exterior_medium() is not None
            or not mi.has_flag(shape.bsdf().flags(), mi.BSDFFlags.Null)):
        return None
    inside = sensor.get_medium() if sensor is not None else None
    if inside is not None and inside is not shape.interior_medium():
        return None
    params = mi.traverse(shape)
    positions, faces = params["vertex_positions"], params["faces"]
    def build():
        return box_of_mesh(np.array(positions), np.array(faces))
    if store is None:
        return build()
    return store.get("one box", (shape, positions.index, faces.index), build, hold=(positions, faces))
