"""Empty-space skipping: a coarse grid of macrocells over a volume, each holding the largest
extinction the medium can produce anywhere inside it.

A macrocell covers B x B x B voxels (the last ones per axis may be smaller). Inside it the
trilinear interpolant depends on the voxel centres of the cell and of its one-voxel border, so
the cell's data range is the (min, max) of the grid dilated by one voxel; the transfer function's
largest extinction over that range (widened by one lookup-table entry, since the table
interpolates between entries) bounds sigma_t in the cell. Where the bound is 0, samples are
skipped: they would add exactly nothing (alpha = 0), so the image is unchanged.

Each cell also holds a signed Chebyshev distance (in cells): d > 0 for an empty cell, whose
distance to the nearest non-empty cell is d, so every cell of the (2d - 1)^3 block centred on it
is empty; d < 0 for a non-empty cell whose block of (2|d| - 1)^3 cells holds no empty cell. At a
sample in an empty cell the march jumps to the first sample past the ray's exit from the empty
block; in a non-empty block it samples without looking the grid up again until the ray leaves the
block. A wide empty region costs a few iterations, and a dense one a few lookups, not one per
cell (Sramek and Kaufman's proximity clouds; Deakin and Knackstedt 2020 measure the same idea
on GPUs).
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from ..core.constants import KernelConstants, owned_floats

#: Voxels per macrocell edge (chosen by measurement, see README).
DEFAULT_BLOCK = 4


def _dilate(a, op):
    """Max (or min) over each voxel and its 26 neighbours (clamped at the border)."""
    out = np.array(a)
    for ax in range(3):
        if out.shape[ax] < 2:
            continue
        prev = out.copy()
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        op(out[tuple(lo)], prev[tuple(hi)], out=out[tuple(lo)])     # neighbour above
        op(out[tuple(hi)], prev[tuple(lo)], out=out[tuple(hi)])     # neighbour below
    return out


def _block_reduce(a, block, op, ax):
    """Reduce axis ``ax`` over consecutive blocks of ``block`` entries (the last may be
    partial); a reshape for the full blocks (``reduceat`` is 20x slower along axis 0)."""
    n = a.shape[ax]
    m = n // block * block
    cut = [slice(None)] * a.ndim
    cut[ax] = slice(0, m)
    full = a[tuple(cut)]
    parts = [op.reduce(full.reshape(a.shape[:ax] + (m // block, block) + a.shape[ax + 1:]), axis=ax + 1)]
    if m < n:
        cut[ax] = slice(m, n)
        parts.append(op.reduce(a[tuple(cut)], axis=ax, keepdims=True))
    return np.concatenate(parts, axis=ax) if len(parts) > 1 else parts[0]


def _window_reduce(a, block, op):
    """Reduce (Z, Y, X) over the windows of the cells: cell c of an axis covers voxels
    [c B - 1, (c + 1) B] (its B voxels and one each side, clamped at the ends; the last cell
    may be partial). One axis at a time, so each pass works on an array B times smaller."""
    for ax in range(3):
        n = a.shape[ax]
        starts = np.arange(0, n, block)
        inner = _block_reduce(a, block, op, ax)
        before = np.take(a, np.maximum(starts - 1, 0), axis=ax)
        after = np.take(a, np.minimum(starts + block, n - 1), axis=ax)
        a = op(inner, op(before, after))
    return a


def cell_ranges(array, block):
    """(min, max) of the data each macrocell's trilinear interpolant can reach, (Mz, My, Mx):
    over the cell's voxels and their one-voxel border (the box's min/max is separable)."""
    a = np.asarray(array, np.float32)
    return _window_reduce(a, block, np.minimum), _window_reduce(a, block, np.maximum)


def max_sigma_over_ranges(compiled, lo, hi, scale=1.0):
    """Largest extinction of a transfer function (a
    :class:`dvr_mi.classification.transfer_function.CompiledTransferFunction`) over data intervals [lo, hi]
    (arrays), widened by one lookup-table entry each way (the table interpolates between
    entries)."""
    tf = compiled.tf
    x0, x1 = compiled.x_range
    pad = (x1 - x0) / max(compiled.entries - 1, 1)
    lo, hi = lo.astype(np.float64) - pad, hi.astype(np.float64) + pad
    best = np.maximum(tf.extinction(lo), tf.extinction(hi))
    return np.maximum(best, range_max(tf.sigma_x, tf.sigma, lo, hi)) * scale


def emptiness(compiled, scale=1.0):
    """What :func:`empty_over_ranges` reads of a compiled transfer function times ``scale``:
    (the pad, one table entry; the extinction's zero runs), hashable. Two transfer functions
    with the same leave the same cells empty (an edit of a point's non-zero opacity keeps the
    macrocell grid).

    Worked numbers: knots 0, 1, 2, 3 with extinctions 0, 0, 2, 0 in a 4-entry table give
    (1.0, ((-inf, 1.0), (3.0, inf)))."""
    x0, x1 = compiled.x_range
    pad = (x1 - x0) / max(compiled.entries - 1, 1)
    return float(pad), compiled.zero_runs if scale > 0.0 else ((-np.inf, np.inf),)


def empty_over_ranges(compiled, lo, hi, scale=1.0):
    """Per data interval [lo, hi] (arrays), whether a transfer function (a
    :class:`dvr_mi.classification.transfer_function.CompiledTransferFunction`) times ``scale`` has no extinction
    anywhere on it, widened by one lookup-table entry each way: where
    :func:`max_sigma_over_ranges` is 0, found as the interval lying inside one of the extinction's
    zero runs (two searches per interval, whatever the knots' count).

    Worked numbers: knots 0, 1, 2, 3 with extinctions 0, 0, 2, 0 have the zero runs (-inf, 1)
    and (3, inf); with a 4-entry table (pad 1) the interval [-5, 0] is empty, [0, 0.5] is not."""
    pad, runs = emptiness(compiled, scale)
    lo, hi = lo.astype(np.float64) - pad, hi.astype(np.float64) + pad
    if not runs:
        return np.zeros(np.shape(lo), bool)
    starts, ends = np.array(runs, np.float64).T
    k = np.searchsorted(starts, lo, side="right") - 1       # the last run starting at or before lo
    run = np.maximum(k, 0)
    return (k >= 0) & (hi <= ends[run])


def range_max(x, values, lo, hi):
    """Per interval [lo, hi] (arrays), the largest of ``values`` at the sorted points ``x`` that
    lie in it (-inf where none does): a sparse table of maxima over runs of 2^j points answers
    each interval with two lookups, so the cost is the intervals' count, not times the points'
    (a ParaView preset has 4097 of them).

    >>> range_max(np.array([0.0, 1, 2, 3]), np.array([5.0, 1, 7, 2]), np.array([0.5, 2.5, 9]), np.array([2.0, 3, 9]))
    array([  7.,   2., -inf])
    """
    x, values = np.asarray(x, np.float64), np.asarray(values, np.float64)
    a = np.searchsorted(x, lo, side="left")
    b = np.searchsorted(x, hi, side="right")         # the points in [lo, hi] are x[a:b]
    table = [values]
    while (1 << len(table)) <= len(values):            # level j: the maxima of x[i:i + 2^j]
        prev, half = table[-1], 1 << (len(table) - 1)
        table.append(np.maximum(prev[:-half], prev[half:]))
    n = np.maximum(b - a, 1)
    j = np.minimum(np.floor(np.log2(n)).astype(np.int64), len(table) - 1)
    out = np.full(np.shape(a), -np.inf)
    for level in np.unique(j):
        sel = (j == level) & (b > a)
        t = table[level]
        out[sel] = np.maximum(t[a[sel]], t[b[sel] - (1 << int(level))])
    return out


#: Largest Chebyshev distance stored (cells); farther cells keep this value, which is safe.
MAX_DISTANCE = 32


def chebyshev_distance(empty, cap=MAX_DISTANCE):
    """Per cell (an array of bools, True = empty): 0 for a non-empty cell, else its Chebyshev
    distance in cells to the nearest non-empty cell, at most ``cap`` (also where there is none).

    Worked numbers: a row of cells ``[full, empty, empty, empty]`` gives ``[0, 1, 2, 3]``; the
    block of cells within distance d - 1 of a cell with distance d holds no non-empty cell.
    """
    empty = np.asarray(empty, bool)
    dist = np.where(empty, cap, 0).astype(np.int32)
    reached = ~empty
    if not reached.any():
        return dist
    for d in range(1, cap):
        reached = _dilate(reached, np.maximum)
        dist[reached & (dist == cap)] = d
        if reached.all():
            break
    return dist


def opaque_transform(transform):
    """A ScalarTransform4f as an ``mi.Transform4f`` read from memory (not baked into kernels)."""
    a = np.array(transform.matrix, np.float64)
    c = KernelConstants(a.ravel())
    return mi.Transform4f(mi.Matrix4f(*[c[i] for i in range(16)]))


def signed_distance(empty, cap=MAX_DISTANCE):
    """The grid's signed Chebyshev distances: > 0 in empty cells (to the nearest non-empty
    cell), < 0 in non-empty cells (minus the distance to the nearest empty cell), |d| <= cap.

    Worked numbers: ``[full, full, empty, empty]`` gives ``[-2, -1, 1, 2]``."""
    empty = np.asarray(empty, bool)
    return np.where(empty, chebyshev_distance(empty, cap), -chebyshev_distance(~empty, cap))


class _CellGrid:
    """A grid of macrocells over a volume's unit cube: ``resolution`` the voxel grid's (X, Y, Z),
    ``block`` voxels per cell edge (the last cell of an axis may be partial), ``shape`` the
    cells' (Mz, My, Mx), read from memory (another volume must not recompile the kernel)."""

    def __init__(self, shape, world_to_unit, resolution, block):
        c = KernelConstants([r / block for r in resolution])
        self.per_unit = [c[i] for i in range(3)]                               # cells per unit
        m = KernelConstants(tuple(shape)[::-1], mi.UInt32)
        self.cells = [m[i] for i in range(3)]                                  # (Mx, My, Mz)
        self.world_to_unit = opaque_transform(world_to_unit)

    def unit_ray(self, ray):
        """(origin, direction) of ``ray`` in the grid's unit cube (once per ray, not per sample)."""
        W = self.world_to_unit
        return W @ mi.Point3f(ray.o), W @ mi.Vector3f(ray.d)

    def cell_at(self, unit_ray, t, active=True):
        """(inside, cell, index): whether the point at ray parameter t lies in the grid, its
        cell's float coordinates per axis and the cell's flat index (clamped into the grid)."""
        ou, du = unit_ray
        up = dr.fma(du, t, ou)
        inside = mi.Bool(active) & dr.all((up >= 0.0) & (up < 1.0))
        cell = [dr.floor(up[i] * self.per_unit[i]) for i in range(3)]
        ci = [dr.minimum(mi.UInt32(dr.maximum(cell[i], 0.0)), self.cells[i] - 1) for i in range(3)]
        return inside, cell, dr.fma(dr.fma(ci[2], self.cells[1], ci[1]), self.cells[0], ci[0])

    def exit(self, unit_ray, cell, reach):
        """The ray parameter where the ray leaves the block of cells within ``reach`` - 1 of
        ``cell`` (reach 1: the cell itself), clipped to the grid (outside it the medium may
        not be empty: Mitsuba's grids clamp)."""
        ou, du = unit_ray
        t_exit = mi.Float(dr.inf)
        for i in range(3):
            s = self.per_unit[i]
            bound = dr.select(du[i] > 0, dr.minimum((cell[i] + reach) / s, 1.0),
                              dr.maximum((cell[i] - reach + 1.0) / s, 0.0))
            t_i = dr.select(du[i] != 0, (bound - ou[i]) / du[i], dr.inf)
            t_exit = dr.minimum(t_exit, t_i)
        return t_exit


class RangeGrid(_CellGrid):
    """The data range (``lo``, ``hi``: (Mz, My, Mx), :func:`cell_ranges`) of each macrocell: what an
    isosurface skips by (a cell whose range holds no iso value adds no crossing)."""

    def __init__(self, lo, hi, world_to_unit, resolution, block):
        super().__init__(np.shape(lo), world_to_unit, resolution, block)
        self.values = owned_floats(np.stack([np.ravel(lo), np.ravel(hi)], axis=1).ravel())

    def range_exit(self, unit_ray, t, active=True):
        """(inside, lo, hi, t_exit) of the cell at ray parameter t: whether it lies in the grid,
        the data range there and where the ray leaves the cell (t itself outside the grid)."""
        inside, cell, index = self.cell_at(unit_ray, t, active)
        lo = dr.gather(mi.Float, self.values, 2 * index, inside)
        hi = dr.gather(mi.Float, self.values, 2 * index + 1, inside)
        return inside, lo, hi, dr.select(inside, self.exit(unit_ray, cell, 1.0), t)


class MacrocellGrid(_CellGrid):
    """Which cells are empty (``empty``, bools (Mz, My, Mx): no extinction anywhere in the
    cell), kept as the signed distances of :func:`signed_distance` in a flat array over the
    grid's unit cube. ``resolution``: the voxel grid's (X, Y, Z); ``block``: voxels per cell
    edge (the last cell of an axis may be partial)."""

    def __init__(self, empty, world_to_unit, resolution, block):
        super().__init__(np.asarray(empty).shape, world_to_unit, resolution, block)
        self.values = owned_floats(signed_distance(np.asarray(empty, bool)))

    def empty_exit(self, unit_ray, t, active=True):
        """(empty, t_exit): whether the point at ray parameter t lies in an empty cell, and the
        ray parameter where the ray leaves the empty block around that cell (or, for a cell
        that is not empty, the cell itself)."""
        inside, cell, index = self.cell_at(unit_ray, t, active)
        d = dr.gather(mi.Float, self.values, index, inside)
        reach = dr.maximum(dr.abs(d), 1.0)              # cells to the block's far face
        return inside & (d > 0.0), dr.select(inside, self.exit(unit_ray, cell, reach), t)


#: Cell layers (along z) of :func:`clear_cells` built at a time (bounds its temporaries).
CLEAR_SLAB = 16


def clear_cells(data, runs):
    """Per trilinear cell of a (Z, Y, X) grid, whether the range of its 8 corners lies inside one
    of ``runs`` (intervals of data values with no extinction, float64: the cell adds nothing),
    packed 32 cells to a uint32 word (bit i % 32 of word i // 32, cell i =
    (cz (Y + 1) + cy) (X + 1) + cx). The cells lie between voxel centres, one more per axis than
    voxels: cell c of an axis spans coordinates [c - 1, c] (voxel centres at integers), its
    corners the voxels c - 1 and c clamped to the grid (as Mitsuba's ``gridvolume`` clamps), so
    the half-voxel borders are cells 0 and X. The same test as the corners' (float32 values,
    compared in float64), one bit instead of 8 values; built CLEAR_SLAB layers at a time (the
    temporaries are those layers', beside one byte per cell).

    Worked numbers: a 1-voxel grid holding 0 with runs [(-inf, 1)] has 2 x 2 x 2 cells, all
    clear: one word, 0xFF."""
    a = np.asarray(data, np.float32)
    Z, Y, X = a.shape
    out = np.empty((Z + 1, Y + 1, X + 1), bool)
    for z0 in range(0, Z + 1, CLEAR_SLAB):
        z1 = min(z0 + CLEAR_SLAB, Z + 1)
        # the voxel layers c - 1 and c of cells z0 .. z1 - 1, clamped, padded likewise in y, x
        s = np.pad(a[np.clip(np.arange(z0 - 1, z1), 0, Z - 1)], ((0, 0), (1, 1), (1, 1)), mode="edge")
        lo, hi = _cell_window(s, np.minimum), _cell_window(s, np.maximum)
        lo, hi = lo.astype(np.float64), hi.astype(np.float64)
        clear = np.zeros(lo.shape, bool)
        for r_lo, r_hi in runs:
            clear |= (lo >= r_lo) & (hi <= r_hi)
        out[z0:z1] = clear
    bits = np.packbits(out.ravel(), bitorder="little")
    bits = np.pad(bits, (0, -len(bits) % 4))
    return bits.view("<u4").astype(np.uint32)


def _cell_window(p, op):
    """op over each 2 x 2 x 2 window of p (one fewer per axis): a cell's 8 corners."""
    p = op(p[:-1], p[1:])
    p = op(p[:, :-1], p[:, 1:])
    return op(p[:, :, :-1], p[:, :, 1:])
