"""Sample shading: the colour a sample emits, given its classified colour.

The integrator calls ``shade(...)`` once per sample; each shading mode is one function here with
the same signature, chosen once per render (so a mode that is not used emits no code).

``emission``: the classical DVR model, the emitted colour is the classified colour c (emission
density c sigma in the emission-absorption integral).
"""
from __future__ import annotations


def emission(colour, sigma_t, p, wo, active):
    """Classical DVR: emitted colour = classified colour."""
    return colour


#: Shading modes by the ``shading`` parameter value of the ``dvr`` integrator.
SHADING_MODES = {"emission": emission}
