"""Bricks of a volume: how a grid is split for sort-last rendering, and what each piece reads.

A grid of resolution (X, Y, Z) is split into N boxes of voxels, a x b x c = N along x, y, z (the
factors that keep the bricks closest to cubes; any N up to the voxel count, not only divisors
of the resolution: the edges along an axis of n bricks sit at floor(i R / n)). A brick *owns*
its voxels' box in world space: the samples of a ray that fall in it (each sample of the global
sample grid in exactly one brick, :func:`owned_steps`); it *reads* that box
grown by GHOST voxels on every side (clipped to the grid), so that trilinear interpolation,
precomputed gradients (central differences at voxel centres) and on-the-fly gradients of every
owned sample see the same voxels as in the whole grid.

Worked numbers: 5 bricks of a 10 x 4 x 4 grid are 5 x 1 x 1, owning x voxels [0, 2), [2, 4),
[4, 6), [6, 8), [8, 10); the second reads [0, 7) with 3 ghost voxels.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from ..rules.compositing import least
from ..rules.steps import Segment

#: Voxels read around a brick: 1 for trilinear interpolation, 1 more for central differences at
#: voxel centres (precomputed gradients), 1 more for central differences of the interpolated field.
GHOST = 3


@dataclass(frozen=True)
class Brick:
    index: int
    lo: tuple            # first owned voxel (x, y, z)
    hi: tuple            # one past the last owned voxel

    @property
    def spec(self) -> str:
        """The ``brick`` parameter of ``tfmedium``: "x0 y0 z0 x1 y1 z1"."""
        return " ".join(str(v) for v in (*self.lo, *self.hi))


def split_counts(n: int, resolution) -> tuple:
    """(a, b, c) bricks along x, y, z with a b c = n, each at most the resolution along its axis,
    that keep the bricks closest to cubes (smallest largest edge in voxels, then the least
    surface: the fewest ghost voxels).

    >>> split_counts(4, (64, 64, 64)), split_counts(5, (10, 4, 4)), split_counts(6, (40, 20, 10))
    ((2, 2, 1), (5, 1, 1), (3, 2, 1))
    """
    if n < 1:
        raise ValueError(f"bricks: the number of bricks must be >= 1, got {n}")
    best = None
    for a in range(1, n + 1):
        if n % a:
            continue
        for b in range(1, n // a + 1):
            if (n // a) % b:
                continue
            c = n // (a * b)
            counts = (a, b, c)
            if any(k > r for k, r in zip(counts, resolution)):
                continue
            edges = [r / k for r, k in zip(resolution, counts)]
            key = (max(edges), sum(edges), counts[::-1])      # cube-like, then least surface
            if best is None or key < best[0]:
                best = (key, counts)
    if best is None:
        raise ValueError(f"bricks: {n} bricks do not fit a grid of {list(resolution)} voxels (a x b x c = {n} "
                         "with each factor at most the resolution along its axis)")
    return best[1]


def layout(n: int, resolution) -> list:
    """The n bricks of a grid (x fastest), see the module docstring."""
    counts = split_counts(n, resolution)
    edges = [[i * r // k for i in range(k + 1)] for r, k in zip(resolution, counts)]
    out = []
    for kz in range(counts[2]):
        for ky in range(counts[1]):
            for kx in range(counts[0]):
                lo = (edges[0][kx], edges[1][ky], edges[2][kz])
                hi = (edges[0][kx + 1], edges[1][ky + 1], edges[2][kz + 1])
                out.append(Brick(len(out), lo, hi))
    return out


def read_region(lo, hi, resolution, ghost=GHOST):
    """The voxel box [lo - ghost, hi + ghost) clipped to the grid: (first voxel, one past last)."""
    return (tuple(max(l - ghost, 0) for l in lo), tuple(min(h + ghost, r) for h, r in zip(hi, resolution)))


def parse_spec(text: str, resolution):
    """(lo, hi) voxel ranges of a ``brick`` parameter "x0 y0 z0 x1 y1 z1", checked against the
    resolution (an empty range is allowed: a brick that owns nothing)."""
    try:
        v = [int(x) for x in text.replace(",", " ").split()]
    except ValueError:
        v = []
    if len(v) != 6:
        raise ValueError(f"parameter 'brick' is '{text}'; expected six integers 'x0 y0 z0 x1 y1 z1' "
                         "(the owned voxel ranges)")
    lo, hi = tuple(v[:3]), tuple(v[3:])
    for axis, (a, b, r) in enumerate(zip(lo, hi, resolution)):
        if not 0 <= a <= b <= r:
            raise ValueError(f"parameter 'brick' is '{text}': the {'xyz'[axis]} range [{a}, {b}) must lie in "
                             f"[0, {r}] (the grid's resolution is {list(resolution)})")
    return lo, hi


def world_box(lo, hi, resolution, bbox_min, bbox_max):
    """World (min, max) corners of the voxel box [lo, hi) of a grid filling [bbox_min, bbox_max]."""
    size = [(b - a) / r for a, b, r in zip(bbox_min, bbox_max, resolution)]
    return ([a + l * s for a, l, s in zip(bbox_min, lo, size)], [a + h * s for a, h, s in zip(bbox_min, hi, size)])


# -- what a brick's render marches and reports ---------------------------------------------------
def owned_steps(media, rule, seg, n):
    """(first step, end step) of the ``n`` steps of a segment that its brick owns: those of the
    global sample grid from the first at or past the ray's entry into the brick's owned box to the
    last before its exit (``rule.first_owned``: a sample on a face belongs to the far brick, a
    pre-integrated step to the brick of its back end; the clipped last step counted right). No
    steps where the ray misses the box."""
    hit, o0, o1 = media.owned(seg.idx, seg.ray)
    first = rule.first_owned(seg, o0, n)
    last = dr.maximum(rule.first_owned(seg, o1, n), first)
    return dr.select(hit, first, n), dr.select(hit, last, n)


def owned_segment(media, seg):
    """The segment clipped to its brick's owned box (empty where the ray misses it): for a rule
    exact on any partition of a segment (``split``), the bricks' parts of a ray add up to the
    whole, the face between two bricks at the same float32 t in both."""
    hit, o0, o1 = media.owned(seg.idx, seg.ray)
    a = dr.maximum(seg.a, o0)
    b = dr.select(hit, dr.maximum(dr.minimum(seg.b, o1), a), a)
    return Segment(seg.ray, seg.idx, a, b, seg.dx, seg.u)


def meets_owned(media, ray):
    """Lanes whose ray meets its brick's owned box ahead of its origin (a brick's render masks
    off the others before tracing: they would add nothing)."""
    hit, _, t1 = media.owned(mi.UInt32(0), ray)
    return hit & (t1 >= 0.0)


def brick_aovs(media, bricked, ray, tau):
    """The AOVs of a brick's render: [transmittance, t_entry] (where the ray enters the brick's
    owned box, at 0 for a camera inside it, inf where it misses: the visibility order in which
    :mod:`dvr_mi.distributed.bricked` composites the bricks); t_entry = 0 for a whole volume."""
    T = dr.exp(-least(tau))
    if not bricked:
        return [T, mi.Float(0.0)]
    hit, t0, t1 = media.owned(mi.UInt32(0), ray)
    t_entry = dr.maximum(t0, 0.0)
    return [T, dr.select(hit & (t1 > t_entry), t_entry, dr.inf)]
