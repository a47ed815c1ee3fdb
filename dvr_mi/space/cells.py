"""The data along a ray inside one trilinear cell, in closed form: the pieces an exact
(ray-splitting) quadrature is built from.

Inside a cell (corners at 8 voxel centres) the trilinear interpolant along a ray is a cubic in the
ray parameter t. These helpers give its coefficients (:func:`cell_cubic`), the points where it
turns (:func:`turning_points`: between them it is monotone, so it crosses each transfer-function
control point at most once), one crossing on a monotone piece (:func:`crossing`) and the exact
optical depth of a piece on which the extinction is linear in the data
(:func:`linear_extinction_depth`). Small functions on Dr.Jit arrays (one lane per ray); t is local
to the cell (0 at the ray's entry), which keeps the powers of t small in float32.

Reference: Weiss and Westermann, "Analytic Ray Splitting for Controlled Precision DVR" (EuroVis
2021), ``CubicPolynomial::getFactors`` and ``Marmitt<3>::evalAll``.
"""
from __future__ import annotations

import drjit as dr


def cell_cubic(c, p, d):
    """(a0, a1, a2, a3) with f(t) = a0 + a1 t + a2 t^2 + a3 t^3 the trilinear interpolant of the
    corner values c (indexed c[i][j][k], i along x) at cell coordinates p + t d (p, d: 3 components
    each, the cell being [0, 1]^3).

    By nested interpolation, one axis at a time, each a polynomial in t times the linear
    x(t) = p + t d of its axis: along x, the four edges' values are linear in t; between them
    along y, the two faces' are quadratic; between those along z, f is cubic. 40 operations
    where the expanded sum over the corners' weights takes 200, and differences of corner values
    (exact in float64 for float32 data) instead of products of weights.

    Worked numbers: c = 1 at corner (1, 1, 1), 0 elsewhere, along p = (0, 0, 0), d = (1, 1, 1):
    f(t) = t^3, so (0, 0, 0, 1); with all corners 2, f = 2 everywhere: (2, 0, 0, 0)."""
    px, py, pz = p
    dx, dy, dz = d

    def lerp(lo, hi, q, dq):
        """lo + (hi - lo) (q + t dq), lo and hi polynomials in t (coefficient lists)."""
        diff = [b - a for a, b in zip(lo, hi)] + [0.0]
        out = [dr.fma(diff[0], q, lo[0])]
        for n in range(1, len(diff)):
            out.append(dr.fma(diff[n], q, dr.fma(diff[n - 1], dq, lo[n] if n < len(lo) else 0.0)))
        return out

    edge = [[lerp([c[0][j][k]], [c[1][j][k]], px, dx) for k in (0, 1)] for j in (0, 1)]
    face = [lerp(edge[0][k], edge[1][k], py, dy) for k in (0, 1)]
    return tuple(lerp(face[0], face[1], pz, dz))


def cubic(a, t):
    """f(t) for coefficients a = (a0, a1, a2, a3), by Horner's rule."""
    a0, a1, a2, a3 = a
    return dr.fma(dr.fma(dr.fma(a3, t, a2), t, a1), t, a0)


def turning_points(a, t_end):
    """(e0, e1): the zeros of f'(t) = 3 a3 t^2 + 2 a2 t + a1 inside (0, t_end), sorted; t_end
    where there is none (so [0, e0], [e0, e1], [e1, t_end] are the monotone pieces, some empty).
    The quadratic's roots by the stable formula (q = -(B + sign(B) sqrt(B^2 - 4AC)) / 2, roots
    q / A and C / q), with the linear and constant cases handled.

    Worked numbers: f = t^3 - 3 t (a = (0, -3, 0, 1)) on (0, 2) turns at t = 1 only: (1, 2)."""
    _, a1, a2, a3 = a
    A, B, C = 3.0 * a3, 2.0 * a2, a1
    disc = B * B - 4.0 * A * C
    root = dr.sqrt(dr.maximum(disc, 0.0))
    q = -0.5 * (B + dr.copysign(root, B))
    quadratic = dr.abs(A) > 1e-12 * (dr.abs(B) + dr.abs(C))
    r0 = dr.select(quadratic, q / A, -C / B)
    r1 = dr.select(quadratic, C / q, dr.inf)
    real = dr.select(quadratic, disc > 0.0, dr.abs(B) > 0.0)
    r0 = dr.select(real & (r0 > 0.0) & (r0 < t_end), r0, t_end)
    r1 = dr.select(real & quadratic & (r1 > 0.0) & (r1 < t_end), r1, t_end)
    return dr.minimum(r0, r1), dr.maximum(r0, r1)


def crossing(a, t0, t1, x, iterations=24):
    """The t in [t0, t1] where the cubic reaches the value x, on a piece where it is monotone and
    f(t0), f(t1) bracket x (else the nearer end): bisection, then one secant step on the last
    bracket. 24 halvings shrink a cell-sized bracket to 6e-8 of it, float32's resolution.

    Worked numbers: f = t^3 on [0, 1] reaches 0.125 at t = 0.5."""
    f0 = cubic(a, t0) - x
    rising = cubic(a, t1) - x > f0
    lo, hi = t0, t1
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = (cubic(a, mid) - x < 0.0) == rising
        lo, hi = dr.select(below, mid, lo), dr.select(below, hi, mid)
    flo, fhi = cubic(a, lo) - x, cubic(a, hi) - x
    span = fhi - flo
    t = dr.select(span != 0.0, lo - flo * (hi - lo) / dr.select(span != 0.0, span, 1.0), lo)
    return dr.clip(t, lo, hi)


def linear_extinction_depth(a, s_knot, sigma_knot, slope, ta, tb):
    """The optical depth from ta to tb of an extinction linear in the data,
    sigma(s) = sigma_knot + slope (s - s_knot), with s = f(t) the cubic a: exactly, with f
    expanded about ta (f(ta + v) = f(ta) + b1 v + b2 v^2 + b3 v^3), so that a short piece is not
    the difference of two large antiderivatives:
    v (sigma(f(ta)) + slope v (b1 / 2 + v (b2 / 3 + v b3 / 4))), v = tb - ta.

    Worked numbers: f = t (a = (0, 1, 0, 0)), sigma(s) = 2 s, from 0 to 1: 1."""
    _, a1, a2, a3 = a
    v = tb - ta
    b1 = dr.fma(dr.fma(3.0 * a3, ta, 2.0 * a2), ta, a1)
    b2 = dr.fma(3.0 * a3, ta, a2)
    sigma_a = dr.fma(slope, cubic(a, ta) - s_knot, sigma_knot)
    return v * dr.fma(slope * v, dr.fma(v, dr.fma(v, 0.25 * a3, b2 * (1.0 / 3.0)), 0.5 * b1), sigma_a)
