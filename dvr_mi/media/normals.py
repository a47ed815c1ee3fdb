"""Gradients of a scalar grid for shading normals (central differences, the classical DVR normal estimate).

* ``precomputed``: central differences at the voxel centres (the grid's "corners" of the
  trilinear cells), G = (f(x+1) - f(x-1)) / 2 per axis with clamped neighbours at the border
  (the same clamp as the field), mapped to world space, stored as a 3-channel texture and
  trilinearly interpolated at the sample.
* ``on_the_fly``: central differences of the interpolated field at the sample itself,
  (f(p + h e_i) - f(p - h e_i)) / 2h along the world axes, h = one voxel: six extra lookups.

World space: with A the linear map from the unit cube [0, 1]^3 of the grid to world space, the
world gradient is A^-T times the unit-cube gradient (non-cubic voxels and rotated volumes).
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from ..core.constants import KernelConstants
from ..space.grids import trilinear

GRADIENT_MODES = ("precomputed", "on_the_fly")


def central_differences(array, unit_to_world):
    """World-space gradient (Z, Y, X, 3) float32 of a (Z, Y, X) grid at its voxel centres.

    ``unit_to_world``: 3x3 linear part of the map from the grid's unit cube to world space.
    Computed in float32, one component at a time, into the output: peak memory is the output plus
    about two grids (a 512^3 volume: 1.5 GiB out, 1 GiB temporary).

    >>> g = central_differences(np.arange(4.0)[None, None, :].repeat(2, 0).repeat(2, 1), np.diag([4.0, 1, 1]))
    >>> g[0, 0, :, 0].tolist()   # slope 1 per voxel = 1 per world unit; clamped ends halve it
    [0.5, 1.0, 1.0, 0.5]
    """
    a = np.asarray(array, np.float32)
    res = np.array(a.shape[::-1], np.float64)              # (X, Y, Z)
    # world gradient = A^-T g_unit, g_unit = res * (index-space central difference)
    M = np.linalg.inv(np.asarray(unit_to_world, np.float64)).T * res[None, :]
    out = np.zeros(a.shape + (3,), np.float32)
    for axis_xyz in range(3):
        ax = 2 - axis_xyz                                  # numpy axis of x, y, z
        n = a.shape[ax]
        g = np.take(a, np.minimum(np.arange(n) + 1, n - 1), axis=ax)
        g -= np.take(a, np.maximum(np.arange(n) - 1, 0), axis=ax)
        g *= 0.5                                           # per voxel step
        for i in range(3):
            if M[i, axis_xyz] != 0.0:
                out[..., i] += np.float32(M[i, axis_xyz]) * g
        del g
    return out


def gradient_texels(tensor, unit_to_world):
    """:func:`central_differences` computed by Dr.Jit from the volume's own (Z, Y, X, 1) tensor,
    with the value itself beside each voxel's gradient: a (Z, Y, X, 4) tensor (gx, gy, gz, f),
    no numpy copies (a 512^3 volume needs its 2 GiB of texels on top of itself). Four channels
    make a voxel's texel one aligned 16-byte packet, which Dr.Jit gathers in one load (a
    3-channel one takes three), and the value in it lets a sample read both at once.

    >>> t = gradient_texels(mi.TensorXf(np.arange(4.0, dtype=np.float32), (1, 1, 4, 1)), np.diag([4.0, 1, 1]))
    >>> np.array(t)[0, 0, :, 0].tolist(), np.array(t)[0, 0, :, 3].tolist()  # slope 1 a world unit; the values
    ([0.5, 1.0, 1.0, 0.5], [0.0, 1.0, 2.0, 3.0])
    """
    Z, Y, X = tensor.shape[:3]
    n = X * Y * Z
    data = tensor.array
    M = np.linalg.inv(np.asarray(unit_to_world, np.float64)).T * np.array([X, Y, Z], np.float64)[None, :]
    out = dr.zeros(mi.Float, 4 * n)
    idx = dr.arange(mi.UInt32, n)
    coords = [idx % X, (idx // X) % Y, idx // (X * Y)]
    strides = [1, X, X * Y]
    sizes = [X, Y, Z]
    g = []
    for a in range(3):
        c = coords[a]
        up = idx + dr.select(c + 1 < sizes[a], strides[a], 0)
        down = idx - dr.select(c > 0, strides[a], 0)
        g.append(0.5 * (dr.gather(mi.Float, data, up) - dr.gather(mi.Float, data, down)))
    for i in range(3):
        comp = sum(float(M[i, j]) * g[j] for j in range(3) if M[i, j] != 0.0) if np.any(M[i] != 0) else mi.Float(0.0)
        dr.scatter(out, comp, idx * 4 + i)
        dr.eval(out)                                          # one component at a time
    dr.scatter(out, dr.gather(mi.Float, data, idx), idx * 4 + 3)
    dr.eval(out)
    return mi.TensorXf(out, shape=(Z, Y, X, 4))


class GradientTexture:
    """A precomputed world-space gradient grid, trilinearly interpolated at world points, the
    field's own values beside it (:func:`gradient_texels`).

    The (Z, Y, X, 4) texels are kept as they are built, in one flat array, and interpolated here
    (cell-centred, clamped at the border: what ``mi.Texture3f`` does, and, where the grid's
    placement is the volume's own, bit for bit its values in the fourth channel)."""

    def __init__(self, tensor, world_to_unit):
        """``tensor``: the volume's (Z, Y, X, 1) data; ``world_to_unit``: ScalarTransform4f
        mapping world points into the grid's unit cube."""
        lin = np.array(world_to_unit.matrix, np.float64)[:3, :3]
        texels = gradient_texels(tensor, np.linalg.inv(lin))
        self.values = texels.array
        Z, Y, X = texels.shape[:3]
        # read from memory: a grid of another resolution reuses the kernel
        c = KernelConstants([X, Y, Z], mi.UInt32)
        self.res = [c[i] for i in range(3)]
        self.world_to_unit = world_to_unit

    def eval_with_value(self, p, active=True):
        """(the gradient, the field's value) at world points p: one packet gather a corner."""
        v = trilinear(self.values, self.res, self.world_to_unit, p, mi.Vector4f, active)
        return mi.Vector3f(v.x, v.y, v.z), v.w

    def eval(self, p, active=True):
        return self.eval_with_value(p, active)[0]


def on_the_fly(field, p, h, active=True):
    """Central differences of a scalar field ``field(p, active) -> Float`` at world points p with
    steps h = (hx, hy, hz) along the world axes."""
    g = []
    for i in range(3):
        e = [0.0, 0.0, 0.0]
        e[i] = h[i]
        e = mi.Vector3f(e)
        g.append((field(p + e, active) - field(p - e, active)) * (0.5 / h[i]))
    return mi.Vector3f(g[0], g[1], g[2])
