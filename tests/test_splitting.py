"""dvr_mi.rules.split.pieces: one cell's emission-absorption integral, split at turning points and control
points, against float64 quadrature of the same cubic and transfer function; the error bound of
the emission's quadrature against the error it bounds."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.rules.preintegrated.tables import GL_NODES, GL_WEIGHTS
from dvr_mi.rules.split.pieces import (KnotTable, PieceBound, StepSum, Stretch, behind, emission_error_bound, integrate_cell,
                              panels_for, piece_room)
from dvr_mi.classification.transfer_function import control_points, parse_inline

#: A narrow band and a tent: knots the cubics cross, some twice on one ray.
TF = "0 0 0 0 0; 0.45 0.2 0.4 0.9 0; 0.5 1 0.8 0.3 30; 0.55 0.9 0.3 0.1 0; 0.8 0.5 0.5 0.5 0; 0.9 1 1 1 4; 1 0 0 0 0"


def F(x):
    return mi.Float64(np.asarray(x, np.float64))


def reference(a, tf, l, n=400001):
    """(tau, C rgb) of the cubic a over u in [0, 1] (length l), float64 midpoint sums on n points
    (error ~1e-11 here: the integrand has kinks at the crossings, O(1/n^2) each)."""
    u = (np.arange(n) + 0.5) / n
    s = a[0] + u * (a[1] + u * (a[2] + u * a[3]))
    rgb, sigma = tf.evaluate(s)
    dt = l / n
    tau = np.cumsum(sigma * dt)
    T = np.exp(-(tau - sigma * dt / 2))
    C = (rgb * (sigma * T * dt)[:, None]).sum(0)
    return tau[-1], C


def test_worked_numbers():
    tau, T, C = behind(F([np.log(2)]), F([0.5]), [F([0.5])] * 3, F([np.log(2)]), F([0.5]), [F([0.5])] * 3)
    assert abs(float(tau[0]) - np.log(4)) < 1e-15 and abs(float(C[0][0]) - 0.75) < 1e-15
    assert float(T[0]) == 0.25
    assert abs(float(piece_room(F([np.log(2)]))[0]) - 0.5) < 1e-15
    assert float(piece_room(F([1e-6]))[0]) == pytest.approx(1e-6, rel=1e-6)
    pb = PieceBound((F([0]), F([1]), F([0]), F([0])), F([0]), F([1]), F([1]), F([0]), F([0]))
    assert float(emission_error_bound(pb, F([0]), F([0.5]))[0]) == 0.0     # s = u, no extinction


@pytest.mark.parametrize("tol", [1e-3, 1e-7])
def test_one_cell_meets_its_allowance(tol):
    """Each channel of a cell's emission within allow x (1 - T_cell) of float64 sums (the pieces'
    shares of the allowance, :func:`piece_room`, sum to that), and its depth exact."""
    tf = parse_inline(TF)
    x, values = control_points(tf)
    table = KnotTable(x, mi.Float(values.astype(np.float32).ravel()), mi.Float([1.0]))
    rng = np.random.default_rng(3)
    # cubics through the band: values in [0.3, 1], some turning inside the cell
    A = rng.uniform(-1, 1, (64, 4)) * [0.2, 1.0, 1.5, 1.0] + [0.6, 0, 0, 0]
    l = 0.7
    inv_allow = [F(np.full(len(A), 1.0 / tol))] * 3
    acc = integrate_cell(Stretch(table, [F(A[:, i]) for i in range(4)], F(l), inv_allow), StepSum.start(), mi.Bool(True))
    assert bool(dr.all(acc.met))
    tau = np.array(acc.tau, np.float64)
    C = np.stack([np.array(c, np.float64) for c in acc.C], 1)
    v32 = values.astype(np.float32).astype(np.float64)       # the values as the medium holds them
    tf32 = parse_inline("; ".join(f"{xi!r} {r!r} {g!r} {b!r} {s!r}" for xi, (r, g, b, s) in zip(x, v32)))
    for i in range(len(A)):
        t_ref, C_ref = reference(A[i], tf32, l)
        assert abs(tau[i] - t_ref) <= 1e-9 * max(t_ref, 1.0), (i, tau[i], t_ref)
        assert np.max(np.abs(C[i] - C_ref)) <= tol * (1 - np.exp(-t_ref)) + 1e-9, (i, C[i], C_ref)


def gauss_legendre(f, ua, ub, panels):
    width = (ub - ua) / panels
    return sum(w * width * f(ua + j * width + x * width) for j in range(panels) for x, w in zip(GL_NODES, GL_WEIGHTS))


def test_the_emission_bound_holds_on_random_pieces_and_panel_counts():
    """The quadrature the bound controls (int s'(u) T(u) du, 4-point Gauss-Legendre on P panels)
    is within :func:`emission_error_bound` for P = 1..16 on pieces from thin to optically thick
    (depth up to ~60), and the bound falls as P grows: the panel count it picks is earned."""
    rng = np.random.default_rng(11)
    n = 300
    a = rng.uniform(-1, 1, (n, 4)) * [1, 1.5, 2, 2]
    sig0, sig_m = rng.uniform(0, 20, n), rng.uniform(-10, 10, n)
    x0 = rng.uniform(-1, 1, n)
    l = rng.uniform(0.1, 3, n)
    u = np.linspace(0, 1, 200001)

    def s(i, v):
        return a[i, 0] + v * (a[i, 1] + v * (a[i, 2] + v * a[i, 3]))

    def ds(i, v):
        return a[i, 1] + v * (2 * a[i, 2] + v * 3 * a[i, 3])

    exact, depth = np.zeros(n), np.zeros(n)
    sigma_of = [lambda v, i=i: np.maximum(sig0[i] + sig_m[i] * (s(i, v) - x0[i]), 0.0) for i in range(n)]
    ok = np.array([np.all(sig0[i] + sig_m[i] * (s(i, u) - x0[i]) >= 0) for i in range(n)])   # a linear piece
    tau_of = []
    for i in range(n):
        sig = sigma_of[i](u) * l[i]
        tau = np.concatenate([[0.0], np.cumsum((sig[1:] + sig[:-1]) / 2 * np.diff(u))])
        tau_of.append(tau)
        g = ds(i, u) * np.exp(-tau)
        exact[i] = np.sum((g[1:] + g[:-1]) / 2 * np.diff(u))
        depth[i] = tau[-1]
    A = [F(a[:, k]) for k in range(4)]
    sig_max = np.array([sigma_of[i](u).max() for i in range(n)])    # (the rule's pieces are monotone: an end's)
    pb = PieceBound(A, F(np.zeros(n)), F(np.ones(n)), F(l), F(sig_m), F(sig_max))
    previous = None
    for P in (1, 2, 4, 8, 16):
        bound = np.array(emission_error_bound(pb, F(depth), F(np.full(n, 0.5 / P))), np.float64)
        got = np.array([gauss_legendre(lambda v, i=i: ds(i, v) * np.exp(-np.interp(v, u, tau_of[i])), 0.0, 1.0, P)
                        for i in range(n)])
        err = np.abs(got - exact)
        assert np.all(err[ok] <= bound[ok] + 1e-8), (P, np.max((err - bound)[ok]))
        if previous is not None:
            assert np.all(bound[ok] <= previous[ok] * (1 + 1e-12))
        previous = bound
    print("depth up to", depth[ok].max(), "bound / error at P = 16, median", np.median((bound / np.maximum(err, 1e-16))[ok]))
    # and the count it picks: a tighter room needs more panels, where the colour varies
    counts = [np.array(panels_for(pb, F(depth), F(np.full(n, w)), mi.Bool(True))[0]) for w in (1e2, 1e6, 1e10)]
    counts = [c[ok] for c in counts]
    print("panels at weights 1e2, 1e6, 1e10: max", [int(c.max()) for c in counts])
    assert np.all(counts[0] <= counts[1]) and np.all(counts[1] <= counts[2]) and counts[2].max() > counts[0].max()


def test_gl_integration_matrix_integrates_cubics_to_each_node():
    """GL_INTEGRATION[i] applied to a cubic's values at the 4 nodes gives its integral from 0 to
    node i, exactly (to float64 round-off); worked numbers: f = 1 gives the nodes themselves."""
    from dvr_mi.rules.preintegrated.tables import GL_NODES
    from dvr_mi.rules.split.pieces import GL_INTEGRATION
    x = np.array(GL_NODES)
    assert np.allclose(GL_INTEGRATION @ np.ones(4), x, atol=1e-15)
    rng = np.random.default_rng(2)
    for _ in range(5):
        c = rng.normal(size=4)
        f = np.polyval(c, x)
        exact = np.polyval(np.polyint(c), x)
        assert np.allclose(GL_INTEGRATION @ f, exact, atol=1e-14)
