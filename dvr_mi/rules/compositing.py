"""Per-sample compositing of the emission-absorption model (the classical 'over' and 'under' operators).

Small functional helpers on Dr.Jit arrays, one formula each, used by the ``dvr`` integrator. With
tau_i = sigma_i dx the optical depth of step i and alpha_i = 1 - exp(-tau_i) its opacity:

* front to back ('over'):  C += T alpha_i c_i,  T = exp(-sum tau)   (1 - accumulated opacity)
* back to front ('under'): C = alpha_i c_i + (1 - alpha_i) C, starting from the background I0.
"""
from __future__ import annotations

from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from ..core.constants import LUMINANCE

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


def kahan_add(s, comp, x):
    """s + x summed with Kahan compensation: returns (s', comp'), where the exact running sum is
    s' - comp' (``comp`` carries the rounding error of the additions so far).

    A plain float32 sum drops every term below half a unit in the last place of the sum: 1e7
    terms of 1e-8 added to 1 leave 1 (a relative error of 9 %); compensated, 1.1 to round-off.
    """
    y = x - comp
    s_next = s + y
    return s_next, (s_next - s) - y


def over(C, C_comp, T, tau, tau_comp, tau_k, c):
    """One front-to-back step: C += T alpha_k c with T = exp(-tau) the transmittance in front of
    the step; returns (C', C_comp', tau', tau_comp', T') with both sums, the radiance C and the
    optical depth tau' = tau + tau_k, Kahan-compensated (:func:`kahan_add`), and T' = exp(-tau').

    The transmittance is exp(-sum of tau), not a running product of (1 - alpha_i): in float32,
    1 - alpha rounds to 1 for tau_k < 3e-8, so a product never decreases over a million such steps.
    Plain float32 sums drift when small terms meet a larger total: 1e6 steps of 1e-9 leave tau
    0.67 % low, and 1e7 steps through a constant medium (sigma 0.7, chord 2) leave C 9-11 % low
    (the late terms T alpha_k c fall below C's rounding unit); both compensated: <= 1e-5
    (tests/test_stability.py). One exp per step: T alpha_k = T - T' when tau_k >= SERIES_LIMIT
    (relative error <= 6e-8 / alpha_k < 1e-6), T times the series below it. The radiance is
    C' - C_comp' (:func:`compensated`).

    Worked numbers: C = 0, T = 1, tau = 0, two steps with tau_k = ln 2 (alpha = 0.5) and c = 1
    give C = 0.5 (T' = 0.5), then C = 0.75 (T' = 0.25); a background I0 behind adds T' I0.
    """
    tau_next, tau_comp_next = kahan_add(tau, tau_comp, tau_k)
    T_next = dr.exp(-tau_next)
    weight = dr.select(tau_k < SERIES_LIMIT, T * _one_minus_exp_series(tau_k), T - T_next)
    C_next, C_comp_next = kahan_add(C, C_comp, type(C)(weight * c))
    return C_next, C_comp_next, tau_next, tau_comp_next, T_next


def over_adjoint(L, L_comp, T, tau, tau_comp, tau_k, c):
    """The adjoint side of :func:`over`: the same step replayed from the other end of the sum.

    ``L`` (compensated by ``L_comp``) is the radiance still to come from this step on, as seen
    at the eye (at the first step: the primal pixel value, background included); ``tau_k`` and
    ``c`` are attached to the parameters, the state is detached. Returns (L', L_comp', tau',
    tau_comp', T', Lo): the state after the step (L' = L - T alpha_k c, the radiance from behind
    the step) and the step's differentiable contribution Lo = T alpha_k c - L' (tau_k -
    detach(tau_k)), whose derivative is this step's part of dL/dtheta (the emission, and the
    attenuation of everything behind: dL/dtau_k = -L'). ``dr.backward_from(dL * Lo)`` or
    ``dr.forward_to(Lo)`` per step gives the gradient in O(1) memory (no tape).

    The peel subtracts each step's emission before the step's contribution is formed: forming it
    from L (this step included) is the known 22 %-wrong ordering.

    Worked numbers: L = 0.75 (two steps of alpha = 0.5, c = 1, no background); the first step
    peels 0.5, so L' = 0.25 and dL/dtau_1 = alpha' c T - L' = 0.5 - 0.25 = 0.25 (finite
    differences of 1 - e^-tau1 + e^-tau1 (1 - e^-tau2) at tau = ln 2 give 0.25).
    """
    Le = T * alpha_from_optical_depth(tau_k) * c
    tau_k0 = dr.detach(tau_k)
    tau_next, tau_comp_next = kahan_add(tau, tau_comp, tau_k0)
    L_next, L_comp_next = kahan_add(L, L_comp, type(L)(-dr.detach(Le)))
    Lo = Le - compensated(L_next, L_comp_next) * (tau_k - tau_k0)
    return L_next, L_comp_next, tau_next, tau_comp_next, dr.exp(-tau_next), Lo


class Pass(NamedTuple):
    """The pass a walk and its marches run in: ``mode``, ``dr.ADMode.Primal`` or, in an adjoint
    pass, ``Forward`` / ``Backward``, and there ``δL``, the adjoint radiance (None in the primal)."""
    mode: object = dr.ADMode.Primal
    δL: object = None

    @property
    def primal(self) -> bool:
        return self.mode == dr.ADMode.Primal


#: The primal pass.
PRIMAL = Pass()


def propagate(mode, δL, Lo, active, δL_out):
    """One differentiable contribution Lo (a ``mi.Spectrum``) of an adjoint pass: backpropagated
    as δL Lo (Backward; returns δL_out unchanged) or its tangent added to δL_out (Forward), all
    channels in one traversal (a traversal clears the edges it used: a second one over the same
    graph would miss what the channels share). Lanes outside ``active`` contribute nothing; a
    contribution that does not depend on any parameter is no error."""
    Lo = dr.select(active & dr.isfinite(Lo), Lo, 0.0)
    if mode == dr.ADMode.Backward:
        dr.backward_from(δL * Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        return δL_out
    return δL_out + type(δL_out)(dr.forward_to(Lo, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad))


def under(C, comp, alpha, c):
    """One back-to-front step: returns (C', comp') with C' = alpha c + (1 - alpha) C (classical
    alpha blending), C = the running value, its Kahan compensation ``comp`` carried as in
    :func:`kahan_add` (each step adds alpha (c - C), which falls below C's rounding unit over
    long rays just as the front-to-back terms do).

    Worked numbers: background C = I0 = 1, then a step with alpha = 0.5 and c = 0 gives 0.5, then a
    step with alpha = 0.5 and c = 1 gives 0.75, equal to the 'over' result 0.5 + 0.25 * 1.
    """
    return kahan_add(C, comp, type(C)(alpha * (c - compensated(C, comp))))


def least(tau):
    """The smallest channel of an optical depth (a Float already is one: no lane reduction):
    the one that decides early ray termination and a brick's transmittance."""
    return tau if isinstance(tau, mi.Float) else dr.min(tau)


def largest(x):
    """The largest channel of a transmittance or radiance (a Float already is one: no lane
    reduction): what bounds an error weighted by it in every channel."""
    return x if isinstance(x, mi.Float) else dr.max(x)


def compensated(s, comp):
    """The value of a Kahan-compensated sum (s, comp): s - comp."""
    return s - comp


class Replay:
    """An adjoint pass's view of one step, for a rule that replays the parts of its steps and
    propagates their contributions itself (``split``'s pieces, ``preintegrated``'s panels; read
    only): ``mode`` (dr.ADMode.Backward or Forward), the ray's adjoint radiance ``δL``, the
    transmittance ``T`` in front of the step and ``rest``, the radiance still to come from the
    step on as the eye sees it (the primal's, peeled step by step), each in the variant's
    channels (:func:`to_channels`; T grey or per channel), as ``Float`` (the rule's arithmetic:
    float64 for ``split``)."""

    def __init__(self, mode, δL, T, rest, Float=None):
        Float = Float or mi.Float64
        self.mode = mode
        self.δL = δL
        self.T = [Float(T)] * len(δL) if isinstance(T, mi.Float) else [Float(T[c]) for c in range(len(δL))]
        self.rest = [Float(rest[c]) for c in range(len(rest))]

    def from_eye(self, C):
        """An r, g, b emission seen from the step's front, as the eye sees it (the variant's
        channels, times the transmittance in front of the step)."""
        return self.at_eye(to_channels(C))

    def at_eye(self, C):
        """An emission in the variant's channels seen from the step's front, as the eye sees it."""
        return [T * c for T, c in zip(self.T, C)]

    def part(self, seen, emitted, tau):
        """The differentiable contribution of one part of the step, as :func:`over_adjoint`'s Lo
        of a step: ``seen``, its emission at the eye (attached), less the radiance behind it
        (the rest, less ``emitted``: the step's emission up to and with the part, at the eye,
        detached: peeled before the contribution is formed) times its optical depth ``tau``
        (attached; one value, or one per channel)."""
        tau = tau if isinstance(tau, list) else [tau] * len(seen)
        return [seen[c] - (self.rest[c] - emitted[c]) * tau[c] for c in range(len(seen))]


def to_channels(C):
    """An r, g, b list in the variant's channels: itself, or its luminance (monochromatic)."""
    if mi.is_monochromatic:
        return [sum(float(LUMINANCE[c]) * C[c] for c in range(3))]
    return list(C)


def contribute(replay, Lo, active, tangent):
    """A replayed part's contribution Lo (the variant's channels, any float type) propagated as
    a step's is (:func:`propagate`)."""
    return propagate(replay.mode, replay.δL, mi.Spectrum(*[mi.Float(v) for v in Lo]), active, tangent)
