"""Ray / axis-aligned box intersection (slab test) for any Mitsuba variant.

``mi.BoundingBox3f.ray_intersect`` cannot be used in every variant: mono and spectral variants
share the rgb variant's ``BoundingBox3f`` type, whose ``ray_intersect`` then rejects their
``Ray3f``. This helper works on the ray's origin and direction only.
"""
from __future__ import annotations

import drjit as dr


def ray_box(o, d, lo, hi):
    """(hit, t0, t1): the ray o + t d is inside the box [lo, hi] for t in [t0, t1].

    Axis-parallel rays (d_i = 0) are inside the slab of axis i iff lo_i <= o_i <= hi_i.

    >>> # a ray from z = 4 towards -z through the cube [-1, 1]^3: hit, t0 = 3, t1 = 5
    """
    t0 = dr.full(type(o.x), -dr.inf, dr.width(o))
    t1 = dr.full(type(o.x), dr.inf, dr.width(o))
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
