"""Where the samples of a ray segment go, and how long a step each one stands for.

A rule splits the segment [a, b] of a ray into n steps and gives, for step k, the sample
position t_k and the step length h_k. Steps tile the segment exactly: sum h_k = b - a.
The integrator calls only :meth:`num_steps` and :meth:`step`, so a new rule (midpoint,
pre-integrated pairs) replaces this class and nothing else.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


class RiemannRule:
    """The seed's Riemann sum: steps of length dx from a, the last one clipped to b, each sampled
    at its front end plus ``u`` times its length.

    ``u = 0`` is the deterministic left-endpoint sum of the seed (first order in dx). With ``u``
    uniform in [0, 1) per ray (jitter), each sample is uniform within its step, so sum sigma(t_k) h_k
    is an unbiased estimate of the optical depth of the segment.

    Worked numbers: a = 0, b = 1, dx = 0.4, u = 0.5 gives n = 3 steps, samples at t = 0.2, 0.6, 0.9
    and lengths h = 0.4, 0.4, 0.2.
    """

    name = "riemann"

    def num_steps(self, a, b, dx, max_steps):
        """Number of steps for [a, b] (0 for an empty segment), at most ``max_steps``."""
        n = dr.ceil(dr.maximum(b - a, 0.0) / dx)
        return mi.UInt32(dr.minimum(n, float(max_steps)))

    def step(self, a, b, dx, k, u):
        """(t_k, h_k) of step k."""
        front = dr.fma(mi.Float(k), dx, a)
        h = dr.clip(b - front, 0.0, dx)
        return dr.fma(u, h, front), h
