"""Per-sample compositing helpers and the quadrature rule, against float64."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.compositing import alpha_from_optical_depth, over, under
from dvr_mi.quadrature import RiemannRule


def test_alpha_is_accurate_for_all_optical_depths():
    tau = np.logspace(-9, 4, 2000)
    got = np.array(alpha_from_optical_depth(mi.Float(tau)), dtype=np.float64)
    exact = -np.expm1(-tau.astype(np.float32).astype(np.float64))
    rel = np.abs(got - exact) / exact
    assert rel.max() < 1e-6
    naive = 1 - np.exp(-np.float32(tau))      # what the float32 textbook formula gives
    assert (np.abs(naive - exact) / exact).max() > 0.5


def test_over_and_under_worked_numbers():
    C = over(mi.Float(0.0), mi.Float(1.0), mi.Float(0.5), mi.Float(1.0))
    C = over(C, mi.Float(0.5), mi.Float(0.5), mi.Float(1.0))
    assert C[0] == pytest.approx(0.75)
    U = under(mi.Float(1.0), mi.Float(0.5), mi.Float(0.0))     # background 1, then black
    U = under(U, mi.Float(0.5), mi.Float(1.0))
    assert U[0] == pytest.approx(0.75)          # = 0.5 + 0.25 * 1 from the 'over' side


def test_riemann_steps_tile_the_segment():
    rule = RiemannRule()
    a, b, dx = 0.3, 1.7, 0.4
    for u in (0.0, 0.5, 0.999):
        n = rule.num_steps(mi.Float(a), mi.Float(b), mi.Float(dx), 1 << 20)[0]
        k = dr.arange(mi.UInt32, n)
        t, h = rule.step(mi.Float(a), mi.Float(b), mi.Float(dx), k, mi.Float(u))
        t, h = np.array(t), np.array(h)
        assert n == 4 and np.sum(h) == pytest.approx(b - a, rel=1e-6)
        front = a + np.arange(n) * dx
        assert np.all((t >= front - 1e-7) & (t <= front + h + 1e-7))
    t, h = rule.step(mi.Float(0.0), mi.Float(1.0), mi.Float(0.4), dr.arange(mi.UInt32, 3), mi.Float(0.5))
    np.testing.assert_allclose(np.array(t), [0.2, 0.6, 0.9], rtol=1e-6)
    np.testing.assert_allclose(np.array(h), [0.4, 0.4, 0.2], rtol=1e-6)
    assert rule.num_steps(mi.Float(1.0), mi.Float(0.5), mi.Float(0.1), 100)[0] == 0
    assert rule.num_steps(mi.Float(0.0), mi.Float(dr.inf), mi.Float(0.1), 100)[0] == 100
