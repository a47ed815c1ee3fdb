"""Per-sample compositing of the emission-absorption model (the seed's 'over' and 'under').

Small functional helpers on Dr.Jit arrays, one formula each, used by the ``dvr`` integrator. With
tau_i = sigma_i dx the optical depth of step i and alpha_i = 1 - exp(-tau_i) its opacity:

* front to back ('over'):  C += T alpha_i c_i,  T = exp(-sum tau)   (T = 1 - accumulated opacity)
* back to front ('under'): C = alpha_i c_i + (1 - alpha_i) C, starting from the background I0.
"""
from __future__ import annotations

import drjit as dr

#: Below this optical depth, 1 - exp(-tau) is evaluated by its Taylor series: the truncation error
#: tau^4/120 (relative) and the float32 cancellation error of 1 - exp(-tau) (~6e-8/tau) are both
#: below 1e-6 on either side of it.
SERIES_LIMIT = 0.1


def alpha_from_optical_depth(tau):
    """Opacity alpha = 1 - exp(-tau) of a step with optical depth tau, accurate for tiny tau.

    In float32, ``1 - exp(-1e-8)`` is 0; the series gives 1e-8. At tau = 1 both give 0.63212.

    >>> alpha_from_optical_depth(mi.Float(1e-8))   # doctest: +SKIP
    [1e-08]
    """
    series = tau * (1.0 - tau * (0.5 - tau * (1.0 / 6.0 - tau * (1.0 / 24.0))))
    return dr.select(tau < SERIES_LIMIT, series, 1.0 - dr.exp(-tau))


def over(C, T, alpha, c):
    """One front-to-back step: returns C + T alpha c, with T the transmittance in front of it.

    The integrator keeps T as exp(-sum of tau), not as a running product of (1 - alpha_i): in
    float32, 1 - alpha rounds to 1 for tau < 3e-8, so a product never decreases over a million
    such steps while the sum of tau stays exact.

    Worked numbers: C = 0, T = 1, two steps with alpha = 0.5 and c = 1 give C = 0.5 (T becomes
    0.5), then C = 0.75 (T becomes 0.25); a background I0 behind adds T I0 = 0.25 I0.
    """
    return type(C)(dr.fma(T * alpha, c, C))


def under(C, alpha, c):
    """One back-to-front step: returns alpha c + (1 - alpha) C (the seed's alpha blending).

    Worked numbers: background C = I0 = 1, then a step with alpha = 0.5 and c = 0 gives 0.5, then a
    step with alpha = 0.5 and c = 1 gives 0.75, equal to the 'over' result 0.5 + 0.25 * 1.
    """
    return type(C)(dr.fma(alpha, c - C, C))
