"""An independent reference for the emission-absorption integral, in float64 numpy.

It shares no code with the ``dvr`` plugin's marcher: its own trilinear interpolation (cell-centred
values, clamped at the edges, as Mitsuba's ``gridvolume``), the exact piecewise-linear transfer
function (:meth:`dvr_mi.classification.transfer_function.TransferFunction.evaluate`, not the plugin's lookup table) and its own quadrature.

Quadrature. Each ray is cut where the trilinear interpolant has kinks (the planes through the voxel
centres, so that the field is a cubic polynomial in t on every piece) and where the field crosses a
transfer-function control point (located by bisection, so sigma and c are smooth on every piece);
each piece is cut into ``k`` equal sub-intervals with ``m`` Gauss-Legendre nodes each. On a sub-interval
[t_j, t_j + h] the optical depth from t_j to every node comes from the degree m-1 interpolant of
sigma at the nodes (a fixed "integration matrix"), so with one evaluation per node

    L = sum_j T_j h sum_i w_i c_i sigma_i exp(-tau_ij) + bg T_end,   T_j = exp(-tau(t_j)).

``reference_radiance`` doubles k until the result changes by less than ``rtol`` (relative to the
largest radiance) and reports the last change as its error estimate.
"""
from __future__ import annotations


import numpy as np

from dvr_mi.validation.references import box_interval


# -- fields ---------------------------------------------------------------------------------------
class GridField:
    """Scalar grid (Z, Y, X) filling the box [lo, hi], values at cell centres, trilinear,
    clamped at the edges (Mitsuba's gridvolume convention). Rays are integrated over the box."""

    def __init__(self, grid, lo, hi):
        self.grid = np.asarray(grid, np.float64)
        self.lo = np.asarray(lo, np.float64)
        self.hi = np.asarray(hi, np.float64)
        self.n = np.array(self.grid.shape[::-1])          # (X, Y, Z)
        self.voxel = (self.hi - self.lo) / self.n

    def value(self, p):
        """Trilinear interpolation at world points p (..., 3)."""
        g = (p - self.lo) / self.voxel - 0.5              # voxel centres at integer g
        i0 = np.floor(g).astype(np.int64)
        f = g - i0
        lo_i = [np.clip(i0[..., a], 0, self.n[a] - 1) for a in range(3)]
        hi_i = [np.clip(i0[..., a] + 1, 0, self.n[a] - 1) for a in range(3)]
        out = 0.0
        for cz in (0, 1):
            wz = f[..., 2] if cz else 1 - f[..., 2]
            iz = hi_i[2] if cz else lo_i[2]
            for cy in (0, 1):
                wy = f[..., 1] if cy else 1 - f[..., 1]
                iy = hi_i[1] if cy else lo_i[1]
                for cx in (0, 1):
                    wx = f[..., 0] if cx else 1 - f[..., 0]
                    ix = hi_i[0] if cx else lo_i[0]
                    out = out + wz * wy * wx * self.grid[iz, iy, ix]
        return out

    def planes(self):
        """Per axis, the coordinates where the interpolant has kinks (voxel-centre planes)."""
        return [self.lo[a] + (np.arange(self.n[a]) + 0.5) * self.voxel[a] for a in range(3)]

    pieces = 1


class AnalyticField:
    """A field f(x, y, z) on the box [lo, hi]; ``planes_xyz``: per axis, where it has kinks or
    jumps; ``pieces``: uniform pieces per ray on top."""

    def __init__(self, fn, lo, hi, planes_xyz=((), (), ()), pieces=64):
        self.fn = fn
        self.lo = np.asarray(lo, np.float64)
        self.hi = np.asarray(hi, np.float64)
        self.planes_xyz = planes_xyz
        self.pieces = pieces

    def value(self, p):
        return self.fn(p[..., 0], p[..., 1], p[..., 2])

    def planes(self):
        return [np.asarray(p, np.float64) for p in self.planes_xyz]


# -- optics ---------------------------------------------------------------------------------------
class TFOptics:
    """sigma and colour from a :class:`~dvr_mi.classification.transfer_function.TransferFunction` (exact
    piecewise-linear evaluation, no table); its control points are where pieces are cut."""

    def __init__(self, tf, scale=1.0):
        self.tf, self.scale = tf, scale
        self.kinks = np.unique(np.concatenate([tf.color_x, tf.sigma_x]))

    def __call__(self, s):
        rgb, sigma = self.tf.evaluate(s)
        return sigma * self.scale, rgb


class DirectOptics:
    """The field is sigma itself (times scale), with a constant colour (heterogeneous media)."""

    kinks = np.zeros(0)

    def __init__(self, scale=1.0, colour=(0.0, 0.0, 0.0)):
        self.scale, self.colour = scale, np.asarray(colour, np.float64)

    def __call__(self, s):
        return s * self.scale, np.broadcast_to(self.colour, np.shape(s) + (3,))


# -- quadrature -----------------------------------------------------------------------------------
def _gauss_rule(m):
    x, w = np.polynomial.legendre.leggauss(m)
    x, w = 0.5 * (x + 1.0), 0.5 * w                       # on [0, 1]
    V = np.vander(x, m, increasing=True)                  # V[i, j] = x_i^j
    P = x[:, None] ** (np.arange(m) + 1) / (np.arange(m) + 1)
    return x, w, P @ np.linalg.inv(V)                     # W[i, k] = int_0^{x_i} l_k


def _cut_points(field, o, d, t0, t1):
    """(R, P + 1) sorted cut points per ray over [t0, t1] (kinks of the field)."""
    cuts = [np.linspace(0, 1, field.pieces + 1)[None, :] * (t1 - t0)[:, None] + t0[:, None]]
    for a, planes in enumerate(field.planes()):
        if len(planes) == 0:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (planes[None, :] - o[:, a:a + 1]) / d[:, a:a + 1]
        cuts.append(np.where(np.isfinite(t) & (t > t0[:, None]) & (t < t1[:, None]), t, t1[:, None]))
    return np.sort(np.concatenate(cuts, axis=1), axis=1)


def _tf_crossings(field, kinks, o, d, ray, a, b, iterations=60):
    """Points (ray, t) where the field crosses a transfer-function control point inside (a, b)."""
    if len(kinks) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    sa = field.value(o[ray] + a[:, None] * d[ray])
    sb = field.value(o[ray] + b[:, None] * d[ray])
    flag = (sa[:, None] - kinks[None, :]) * (sb[:, None] - kinks[None, :]) < 0
    iv, ik = np.nonzero(flag)
    if len(iv) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    lo, hi, x = a[iv].copy(), b[iv].copy(), kinks[ik]
    up = sa[iv] < x                                       # field rises through x on this interval
    r = ray[iv]
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = field.value(o[r] + mid[:, None] * d[r]) < x
        go_right = below == up
        lo = np.where(go_right, mid, lo)
        hi = np.where(go_right, hi, mid)
    return r, 0.5 * (lo + hi)


def _radiance_once(field, optics, rays, k, m):
    """One quadrature pass with k sub-intervals per piece over ``rays`` (o, d, bg, keep: as
    :func:`reference_radiance`'s): (L (R, 3), tau (R,))."""
    o, d, bg, keep = rays
    x, w, W = _gauss_rule(m)
    R = len(o)
    t0, t1 = box_interval(o, d, field.lo, field.hi)
    if keep is not None:
        t0, t1 = keep(o, d, t0, t1)
    t1 = np.maximum(t1, t0)
    pts = _cut_points(field, o, d, t0, t1)
    frac = np.linspace(0, 1, k + 1)[:-1]
    sub = pts[:, :-1, None] + np.diff(pts, axis=1)[:, :, None] * frac[None, None, :]
    ray = np.repeat(np.arange(R), sub.shape[1] * k)
    a = sub.reshape(-1)
    b = np.concatenate([sub.reshape(R, -1)[:, 1:], pts[:, -1:]], axis=1).reshape(-1)
    keep = b > a
    ray, a, b = ray[keep], a[keep], b[keep]
    # cut again where the field crosses a transfer-function control point
    cr, ct = _tf_crossings(field, optics.kinks, o, d, ray, a, b)
    if len(cr):
        starts = np.concatenate([a, ct])
        rays = np.concatenate([ray, cr])
        order = np.lexsort((starts, rays))
        starts, rays = starts[order], rays[order]
        ends = np.concatenate([starts[1:], [0.0]])
        last = np.concatenate([rays[1:] != rays[:-1], [True]])
        ends[last] = t1[rays[last]]
        ray, a, b = rays, starts, ends
    h = b - a
    tn = a[:, None] + h[:, None] * x[None, :]                       # (I, m)
    p = o[ray][:, None, :] + tn[..., None] * d[ray][:, None, :]
    sigma, colour = optics(field.value(p))                          # (I, m), (I, m, 3)
    dtau = h * (sigma @ w)
    tau_local = h[:, None] * (sigma @ W.T)
    emit = h[:, None] * np.einsum("i,Iic->Ic", w, colour * (sigma * np.exp(-tau_local))[..., None])
    csum = np.cumsum(dtau)
    first = np.searchsorted(ray, np.arange(R))                      # index of each ray's first interval
    offset = np.where(first < len(ray), np.concatenate([[0.0], csum])[np.minimum(first, len(ray))], 0.0)
    tau_before = csum - dtau - offset[ray]
    L = np.zeros((R, 3))
    np.add.at(L, ray, np.exp(-tau_before)[:, None] * emit)
    tau = np.bincount(ray, weights=dtau, minlength=R)
    return L + np.exp(-tau)[:, None] * bg, tau


def reference_radiance(field, optics, o, d, bg=0.0, rtol=1e-8, m=6, k0=1, kmax=64,
                       max_evals=3_000_000, keep=None):
    """Radiance along rays (o, d: (R, 3); bg: scalar, (3,) or (R, 3)) through ``field`` under the
    emission-absorption model. Returns (L (R, 3), tau (R,), error estimate): k is doubled until
    the result changes by at most rtol relative to max |L|; the estimate is the last change.
    ``keep``: None, or (o, d, t0, t1) -> (t0, t1), each ray's interval in the field's box cut to
    what a clipping plane or a crop box keeps (one interval: a convex cut)."""
    o = np.asarray(o, np.float64).reshape(-1, 3)
    d = np.asarray(d, np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    bg = np.broadcast_to(np.asarray(bg, np.float64), (len(o), 3)) if np.ndim(bg) < 2 else np.asarray(bg, np.float64)
    pieces = field.pieces + sum(len(p) for p in field.planes()) + 1
    L_all, tau_all, err = np.zeros((len(o), 3)), np.zeros(len(o)), 0.0
    k, L_prev = k0, None
    while True:
        chunk = max(1, int(max_evals // (pieces * k * m)))
        for s in range(0, len(o), chunk):
            sl = slice(s, s + chunk)
            L_all[sl], tau_all[sl] = _radiance_once(field, optics, (o[sl], d[sl], bg[sl], keep), k, m)
        if L_prev is not None:
            err = float(np.max(np.abs(L_all - L_prev)) / max(np.max(np.abs(L_all)), 1e-300))
            if err <= rtol or k >= kmax:
                return L_all.copy(), tau_all.copy(), err
        L_prev = L_all.copy()
        k *= 2
