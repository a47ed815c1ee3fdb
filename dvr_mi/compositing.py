"""Per-sample compositing of the emission-absorption model (the seed's 'over' and 'under').

Small functional helpers on Dr.Jit arrays, one formula each, used by the ``dvr`` integrator. With
tau_i = sigma_i dx the optical depth of step i and alpha_i = 1 - exp(-tau_i) its opacity:

* front to back ('over'):  C += T alpha_i c_i,  T = exp(-sum tau)   (1 - accumulated opacity)
* back to front ('under'): C = alpha_i c_i + (1 - alpha_i) C, starting from the background I0.
"""
from __future__ import annotations

import drjit as dr

#: Below this optical depth, 1 - exp(-tau) is evaluated by its Taylor series: the truncation error
#: tau^4/120 (relative) and the float32 cancellation error of 1 - exp(-tau) (~6e-8/tau) are both
#: below 1e-6 on either side of it.
SERIES_LIMIT = 0.1


def _one_minus_exp_series(tau):
    return tau * (1.0 - tau * (0.5 - tau * (1.0 / 6.0 - tau * (1.0 / 24.0))))


def alpha_from_optical_depth(tau):
    """Opacity alpha = 1 - exp(-tau) of a step with optical depth tau, accurate for tiny tau.

    In float32, ``1 - exp(-1e-8)`` is 0; the series gives 1e-8. At tau = 1 both give 0.63212.
    """
    return dr.select(tau < SERIES_LIMIT, _one_minus_exp_series(tau), 1.0 - dr.exp(-tau))


def over(C, T, tau, comp, tau_k, c):
    """One front-to-back step: C += T alpha_k c with T = exp(-tau) the transmittance in front of
    the step; returns (C', tau', comp', T') with tau' = tau + tau_k summed with Kahan
    compensation (``comp`` carries the rounding error), and T' = exp(-tau').

    The transmittance is exp(-sum of tau), not a running product of (1 - alpha_i): in float32,
    1 - alpha rounds to 1 for tau_k < 3e-8, so a product never decreases over a million such steps.
    The plain float32 sum drifts too when tiny terms meet a larger total (1e6 steps of 1e-9: tau
    0.67 % low); the compensated sum is exact to round-off (measured in tests/test_stability.py).
    One exp per step: T alpha_k = T - T' when tau_k >= SERIES_LIMIT (relative error
    <= 6e-8 / alpha_k < 1e-6), T times the series below it.

    Worked numbers: C = 0, T = 1, tau = 0, two steps with tau_k = ln 2 (alpha = 0.5) and c = 1
    give C = 0.5 (T' = 0.5), then C = 0.75 (T' = 0.25); a background I0 behind adds T' I0.
    """
    y = tau_k - comp
    tau_next = tau + y
    comp_next = (tau_next - tau) - y
    T_next = dr.exp(-tau_next)
    weight = dr.select(tau_k < SERIES_LIMIT, T * _one_minus_exp_series(tau_k), T - T_next)
    return type(C)(dr.fma(weight, c, C)), tau_next, comp_next, T_next


def under(C, alpha, c):
    """One back-to-front step: returns alpha c + (1 - alpha) C (the seed's alpha blending).

    Worked numbers: background C = I0 = 1, then a step with alpha = 0.5 and c = 0 gives 0.5, then a
    step with alpha = 0.5 and c = 1 gives 0.75, equal to the 'over' result 0.5 + 0.25 * 1.
    """
    return type(C)(dr.fma(alpha, c - C, C))
