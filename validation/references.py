"""Closed-form references for the emission-absorption model, in float64 numpy.

With emission c sigma (the DVR model, c constant along the ray) and tau = optical depth:

    L = c (1 - exp(-tau)) + L_bg exp(-tau)

which covers constant media (tau = sigma D), linearly varying density (tau = a D + b D^2 / 2)
and, step by step, stacks of piecewise-constant slabs. Chord lengths come from the exact
ray/sphere and ray/box intersections. Camera rays come from Mitsuba's own sensor
(``sensor.sample_ray``), so pixel-footprint averages follow its camera conventions exactly while
sharing no code with the ray marcher.
"""
from __future__ import annotations

import numpy as np


def emission_absorption(c, tau, bg):
    """L = c (1 - e^-tau) + bg e^-tau (constant colour c, optical depth tau, background bg).

    >>> float(emission_absorption(0.8, 2.0, 0.5))   # doctest: +ELLIPSIS
    0.759399...
    """
    T = np.exp(-np.asarray(tau, dtype=np.float64))
    return c * -np.expm1(-np.asarray(tau, dtype=np.float64)) + bg * T


def linear_density_depth(a, b, D):
    """Optical depth of sigma(t) = a + b t over [0, D]: a D + b D^2 / 2."""
    return a * D + 0.5 * b * np.square(D)


def slabs_radiance(colours, sigmas, lengths, bg):
    """Piecewise-constant slabs, front (eye side) first: sum_i T_i c_i (1 - e^{-sigma_i l_i}) + T bg."""
    L, T = 0.0, 1.0
    for c, s, l in zip(colours, sigmas, lengths):
        a = -np.expm1(-s * l)
        L = L + T * a * c
        T = T * (1.0 - a)
    return L + T * bg


def sphere_chord(o, d, centre=(0.0, 0.0, 0.0), radius=1.0):
    """Length of ray o + t d (t >= 0, d unit) inside a sphere; 0 if it misses. o, d: (..., 3)."""
    oc = np.asarray(o, np.float64) - np.asarray(centre, np.float64)
    d = np.asarray(d, np.float64)
    b = np.sum(oc * d, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - radius * radius)
    root = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = np.maximum(-b - root, 0.0), -b + root
    return np.where((disc > 0) & (t1 > 0), t1 - t0, 0.0)


def box_interval(o, d, lo, hi):
    """(t0, t1) of ray o + t d inside the box [lo, hi] (t0 clipped at 0); t1 <= t0 if it misses."""
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (np.asarray(lo, np.float64) - o) * inv
        tb = (np.asarray(hi, np.float64) - o) * inv
    near = np.where(d == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), np.minimum(ta, tb))
    far = np.where(d == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), np.maximum(ta, tb))
    return np.maximum(near.max(axis=-1), 0.0), far.min(axis=-1)


def box_chord(o, d, lo=(-1.0, -1.0, -1.0), hi=(1.0, 1.0, 1.0)):
    t0, t1 = box_interval(o, d, lo, hi)
    return np.maximum(t1 - t0, 0.0)


# -- camera rays ---------------------------------------------------------------------------------
def pixel_rays(sensor, sub: int = 1):
    """Rays of a Mitsuba sensor through a sub x sub grid of midpoints in every pixel.

    Returns (o, d) of shape (H, W, sub * sub, 3), float64, from ``sensor.sample_ray`` (Mitsuba's
    own camera model: perspective, orthographic, radiancemeter ...).
    """
    import drjit as dr
    import mitsuba as mi
    W, H = sensor.film().crop_size()
    s = (np.arange(sub) + 0.5) / sub
    px = (np.arange(W)[:, None] + s[None, :]).reshape(-1) / W       # (W * sub,)
    py = (np.arange(H)[:, None] + s[None, :]).reshape(-1) / H
    u, v = np.meshgrid(px, py)                                       # (H sub, W sub)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(mi.Float(u.ravel()), mi.Float(v.ravel())),
                               mi.Point2f(0.5, 0.5))
    o = np.stack([np.array(ray.o[i], np.float64) for i in range(3)], -1)
    d = np.stack([np.array(ray.d[i], np.float64) for i in range(3)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)

    def arrange(a):
        a = np.broadcast_to(a, (u.size, 3)) if a.shape[0] != u.size else a
        return a.reshape(H, sub, W, sub, 3).transpose(0, 2, 1, 3, 4).reshape(H, W, sub * sub, 3)
    dr.eval()
    return arrange(o), arrange(d)


def footprint_average(sensor, radiance_of_rays, sub: int = 16):
    """Per-pixel mean and standard deviation over each pixel's footprint (box filter) of a
    closed form ``radiance_of_rays(o, d) -> (..., C) or (...)``, for a Mitsuba sensor."""
    o, d = pixel_rays(sensor, sub)
    L = np.asarray(radiance_of_rays(o, d), dtype=np.float64)
    return L.mean(axis=2), L.std(axis=2)
