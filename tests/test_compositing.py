"""Per-sample compositing helpers and the quadrature rule, against float64."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.rules.compositing import alpha_from_optical_depth, compensated, kahan_add, over, under


def test_alpha_is_accurate_for_all_optical_depths():
    tau = np.logspace(-9, 4, 2000)
    got = np.array(alpha_from_optical_depth(mi.Float(tau)), dtype=np.float64)
    exact = -np.expm1(-tau.astype(np.float32).astype(np.float64))
    rel = np.abs(got - exact) / exact
    assert rel.max() < 1e-6
    naive = 1 - np.exp(-np.float32(tau))      # what the float32 textbook formula gives
    assert (np.abs(naive - exact) / exact).max() > 0.5


def test_over_and_under_worked_numbers():
    ln2 = mi.Float(np.log(2.0))
    zero = mi.Float(0.0)
    C, Cc, tau, comp, T = over(zero, zero, mi.Float(1.0), zero, zero, ln2, mi.Float(1.0))
    assert C[0] == pytest.approx(0.5) and T[0] == pytest.approx(0.5)
    C, Cc, tau, comp, T = over(C, Cc, T, tau, comp, ln2, mi.Float(1.0))
    assert compensated(C, Cc)[0] == pytest.approx(0.75) and T[0] == pytest.approx(0.25)
    assert tau[0] == pytest.approx(2 * np.log(2))
    U, Uc = under(mi.Float(1.0), zero, mi.Float(0.5), mi.Float(0.0))     # background 1, then black
    U, Uc = under(U, Uc, mi.Float(0.5), mi.Float(1.0))
    assert compensated(U, Uc)[0] == pytest.approx(0.75)          # = 0.5 + 0.25 * 1 from the 'over' side


def test_kahan_sum_keeps_terms_below_the_rounding_unit():
    """10^5 terms of 1e-8 added to 1 in float32 (numpy scalars: the helper is generic): a plain
    sum stays 1 (each term is below half its unit in the last place), the compensated one gives
    1.001."""
    one, x = np.float32(1.0), np.float32(1e-8)
    s, comp, plain = one, np.float32(0.0), one
    for _ in range(100_000):
        s, comp = kahan_add(s, comp, x)
        plain = plain + x
    assert plain == one and s.dtype == np.float32
    assert float(compensated(s, comp)) == pytest.approx(1.001, rel=1e-6)


def test_over_weight_is_accurate_for_all_step_depths():
    """T alpha_k from over() against float64, tau_k from 1e-9 to 1e2, several T in front. Beyond
    the 1e-6 relative error of the step formula, rounding tau + tau_k to float32 moves T' by up
    to T' x 6e-8 x (tau + tau_k): allowed (it is the same for any summed-depth form)."""
    tau_k = np.logspace(-9, 2, 500)
    for tau0 in (0.0, 0.7, 20.0):
        C, _, _, _, _ = over(mi.Float(np.zeros_like(tau_k)), mi.Float(0.0), mi.Float(np.full_like(tau_k, np.exp(-tau0))),
                             mi.Float(np.full_like(tau_k, tau0)), mi.Float(0.0), mi.Float(tau_k), mi.Float(1.0))
        tk = tau_k.astype(np.float32).astype(np.float64)
        exact = np.exp(-np.float64(np.float32(tau0))) * -np.expm1(-tk)
        T = np.exp(-np.float64(np.float32(tau0)))
        bound = 2e-6 * exact + 2 * 6e-8 * (tau0 + tk) * T
        assert np.all(np.abs(np.array(C) - exact) <= bound)
