"""Empty-space skipping: a coarse grid of macrocells over a volume, each holding the largest
extinction the medium can produce anywhere inside it.

A macrocell covers B x B x B voxels (the last ones per axis may be smaller). Inside it the
trilinear interpolant depends on the voxel centres of the cell and of its one-voxel border, so
the cell's data range is the (min, max) of the grid dilated by one voxel; the transfer function's
largest extinction over that range (widened by one lookup-table entry, since the table
interpolates between entries) bounds sigma_t in the cell. Where the bound is 0, samples are
skipped: they would add exactly nothing (alpha = 0), so the image is unchanged.

At a sample in an empty cell the march jumps to the first sample past the cell's exit (the ray's
exit from the cell box, computed in the grid's unit cube). Each empty cell costs one iteration.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from .constants import KernelConstants

#: Voxels per macrocell edge (chosen by measurement, see README).
DEFAULT_BLOCK = 8


def _dilate(a, op):
    """Max (or min) over each voxel and its 26 neighbours (clamped at the border)."""
    out = a
    for ax in range(3):
        n = a.shape[ax]
        lo = np.take(out, np.maximum(np.arange(n) - 1, 0), axis=ax)
        hi = np.take(out, np.minimum(np.arange(n) + 1, n - 1), axis=ax)
        out = op(op(out, lo), hi)
    return out


def _block_reduce(a, block, op):
    """Reduce (Z, Y, X) over blocks of block^3 voxels (partial blocks at the far ends)."""
    for ax in range(3):
        idx = np.arange(0, a.shape[ax], block)
        a = op.reduceat(a, idx, axis=ax)
    return a


def cell_ranges(array, block):
    """(min, max) of the data each macrocell's trilinear interpolant can reach, (Mz, My, Mx).

    Computed one layer of cells at a time (block + 2 slices), so the temporaries stay small
    next to the volume."""
    a = np.asarray(array, np.float32)
    nz = a.shape[0]
    lows, highs = [], []
    for z0 in range(0, nz, block):
        z1 = min(z0 + block, nz)
        lo, hi = max(z0 - 1, 0), min(z1 + 1, nz)
        chunk = a[lo:hi]
        inner = slice(z0 - lo, z0 - lo + (z1 - z0))
        lows.append(_block_reduce(_dilate(chunk, np.minimum)[inner], block, np.minimum))
        highs.append(_block_reduce(_dilate(chunk, np.maximum)[inner], block, np.maximum))
    return np.concatenate(lows, axis=0), np.concatenate(highs, axis=0)


def max_sigma_over_ranges(tf, lo, hi, lut_size, scale=1.0):
    """Largest extinction of a transfer function over data intervals [lo, hi] (arrays), widened
    by one lookup-table entry each way (the table interpolates between entries)."""
    x0, x1 = tf.x_range
    pad = (x1 - x0) / max(lut_size - 1, 1)
    lo, hi = lo.astype(np.float64) - pad, hi.astype(np.float64) + pad
    best = np.maximum(tf.evaluate(lo)[1], tf.evaluate(hi)[1])
    for x, s in zip(tf.sigma_x, tf.sigma):
        best = np.where((x >= lo) & (x <= hi), np.maximum(best, s), best)
    return best * scale


def opaque_transform(transform):
    """A ScalarTransform4f as an ``mi.Transform4f`` read from memory (not baked into kernels)."""
    a = np.array(transform.matrix, np.float64)
    c = KernelConstants(a.ravel())
    return mi.Transform4f(mi.Matrix4f(*[c[i] for i in range(16)]))


class MacrocellGrid:
    """Per-cell extinction bounds as a nearest-neighbour texture over the grid's unit cube.
    ``resolution``: the voxel grid's (X, Y, Z); ``block``: voxels per cell edge (the last cell
    of an axis may be partial)."""

    def __init__(self, bound, world_to_unit, resolution, block):
        # opaque: another volume or transfer function must not recompile the kernel
        c = KernelConstants([*bound.shape[::-1], *[r / block for r in resolution]])
        self.cells = [c[i] for i in range(3)]                                  # (Mx, My, Mz)
        self.per_unit = [c[3 + i] for i in range(3)]                           # cells per unit
        self.texture = mi.Texture3f(mi.TensorXf(np.asarray(bound, np.float32)[..., None]), use_accel=False,
                                    filter_mode=dr.FilterMode.Nearest, wrap_mode=dr.WrapMode.Clamp)
        self.world_to_unit = opaque_transform(world_to_unit)

    def empty_exit(self, ray, p, active=True):
        """(empty, t_exit): whether world point p = ray(t) lies in an empty cell, and the ray
        parameter where the ray leaves that cell."""
        W = self.world_to_unit
        up = W @ mi.Point3f(p)
        inside = mi.Bool(active) & dr.all((up >= 0.0) & (up < 1.0))
        ou, du = W @ mi.Point3f(ray.o), W @ mi.Vector3f(ray.d)
        t_exit = mi.Float(dr.inf)
        tc = []
        for i in range(3):
            s = self.per_unit[i]
            c = dr.floor(up[i] * s)
            tc.append((c + 0.5) / self.cells[i])                    # the cell's texel centre
            bound = dr.select(du[i] > 0, dr.minimum((c + 1.0) / s, 1.0), c / s)
            t_i = dr.select(du[i] != 0, (bound - ou[i]) / du[i], dr.inf)
            t_exit = dr.minimum(t_exit, t_i)
        empty = inside & (self.texture.eval(mi.Point3f(tc), inside)[0] <= 0.0)
        return empty, t_exit
