"""dvr_mi.space.cells against float64 numpy: the cubic is the trilinear interpolant along the ray, the
turning points split it into monotone pieces, crossings hit their value, depths are the integral."""
import numpy as np
import mitsuba as mi

from dvr_mi.space.cells import cell_cubic, crossing, cubic, linear_extinction_depth, turning_points

RNG = np.random.default_rng(7)
N = 2000


def trilinear(c, q):
    """float64 trilinear interpolation of corners c (2, 2, 2) at cell points q (n, 3)."""
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    out = 0.0
    for i in (0, 1):
        for j in (0, 1):
            for k in (0, 1):
                w = (x if i else 1 - x) * (y if j else 1 - y) * (z if k else 1 - z)
                out = out + c[:, i, j, k] * w
    return out


def rays(n=N):
    """Corners, entry points and directions of n random rays in a cell, and each one's exit t."""
    c = RNG.uniform(-1, 1, (n, 2, 2, 2))
    p = RNG.uniform(0, 1, (n, 3))
    d = RNG.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        t_exit = np.min(np.where(d > 0, (1 - p) / d, np.where(d < 0, -p / d, np.inf)), axis=1)
    return c, p, d, t_exit


def coefficients(c, p, d):
    C = [[[mi.Float(c[:, i, j, k]) for k in (0, 1)] for j in (0, 1)] for i in (0, 1)]
    return cell_cubic(C, [mi.Float(p[:, i]) for i in range(3)], [mi.Float(d[:, i]) for i in range(3)])


def test_worked_numbers():
    one = [[[0.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]]
    assert [float(v) for v in cell_cubic(one, [0.0] * 3, [1.0] * 3)] == [0, 0, 0, 1]
    assert float(turning_points((mi.Float(0), mi.Float(-3), mi.Float(0), mi.Float(1)), 2.0)[0][0]) == 1.0
    t3 = (mi.Float(0), mi.Float(0), mi.Float(0), mi.Float(1))
    assert abs(float(crossing(t3, mi.Float(0), mi.Float(1), 0.125)[0]) - 0.5) < 1e-6
    assert abs(float(linear_extinction_depth((mi.Float(0), mi.Float(1), mi.Float(0), mi.Float(0)),
                                             0.0, 0.0, 2.0, mi.Float(0), mi.Float(1))[0]) - 1.0) < 1e-7


def test_the_cubic_is_the_trilinear_interpolant_along_the_ray():
    c, p, d, t_exit = rays()
    a = coefficients(c, p, d)
    for s in (0.0, 0.3, 0.77, 1.0):
        t = s * t_exit
        ref = trilinear(c, p + t[:, None] * d)
        got = np.array(cubic(a, mi.Float(t)), np.float64)
        assert np.max(np.abs(got - ref)) < 2e-6, s          # corners in [-1, 1]: float32 round-off


def test_in_float64_the_cubic_is_exact_to_round_off():
    """What the split rule computes in (float64): the same functions, float64 lanes."""
    c, p, d, t_exit = rays()
    C = [[[mi.Float64(c[:, i, j, k]) for k in (0, 1)] for j in (0, 1)] for i in (0, 1)]
    a = cell_cubic(C, [mi.Float64(p[:, i]) for i in range(3)], [mi.Float64(d[:, i]) for i in range(3)])
    for s in (0.0, 0.3, 0.77, 1.0):
        t = s * t_exit
        got = np.array(cubic(a, mi.Float64(t)), np.float64)
        assert np.max(np.abs(got - trilinear(c, p + t[:, None] * d))) < 1e-14, s


def test_pieces_between_turning_points_are_monotone():
    c, p, d, t_exit = rays()
    e0, e1 = (np.array(e, np.float64) for e in turning_points(coefficients(c, p, d), mi.Float(t_exit)))
    assert np.all((0 <= e0) & (e0 <= e1) & (e1 <= t_exit * (1 + 1e-6)))
    s = np.linspace(0, 1, 201)
    for lo, hi in ((np.zeros(N), e0), (e0, e1), (e1, t_exit)):
        t = lo[:, None] + s[None, :] * (hi - lo)[:, None]
        f = trilinear(np.repeat(c, len(s), 0), (p[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3))
        df = np.diff(f.reshape(N, -1), axis=1)
        # one sign per piece, up to float32 placement of the turning point (a flat stretch near it)
        tol = 1e-5
        assert np.all((df >= -tol).all(axis=1) | (df <= tol).all(axis=1))


def test_crossings_hit_their_value():
    c, p, d, t_exit = rays()
    a = coefficients(c, p, d)
    e0, _ = turning_points(a, mi.Float(t_exit))
    f0, f1 = np.array(cubic(a, mi.Float(0.0))), np.array(cubic(a, e0))
    x = f0 + RNG.uniform(0, 1, N) * (f1 - f0)                  # a value the first piece reaches
    t = crossing(a, mi.Float(0.0), e0, mi.Float(x))
    got = trilinear(c, p + np.array(t, np.float64)[:, None] * d)
    assert np.max(np.abs(got - x)) < 1e-5


def test_linear_extinction_depth_is_the_integral():
    c, p, d, t_exit = rays(200)
    a = coefficients(c, p, d)
    s_knot, sigma_knot, slope = 0.2, 3.0, 5.0
    got = np.array(linear_extinction_depth(a, s_knot, sigma_knot, slope, mi.Float(0.0), mi.Float(t_exit)))
    s = np.linspace(0, 1, 2001)
    t = s[None, :] * t_exit[:, None]
    f = trilinear(np.repeat(c, len(s), 0), (p[:, None, :] + t[..., None] * d[:, None, :]).reshape(-1, 3)).reshape(200, -1)
    ref = np.trapezoid(sigma_knot + slope * (f - s_knot), t, axis=1)   # the integrand is a cubic: trapezoid error ~1e-7
    assert np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1.0)) < 1e-5
