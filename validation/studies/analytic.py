"""Study: dvr against closed forms (constant media, slabs, linear density, sphere from inside).

Every case renders with jitter off, float32, and compares per pixel (or per ray) with a float64
closed form from :mod:`dvr_mi.validation.references`. Where pixels straddle an edge, the reference is the
closed form averaged over the pixel footprint (16x16 sub-rays from Mitsuba's own camera), and the
render uses 256 stratified samples per pixel; the tolerance of such a pixel adds 5 standard errors
of its footprint variation. Elsewhere the tolerance is 1e-4 relative.
"""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.references import (box_chord, emission_absorption, footprint_average,
                               slabs_radiance, sphere_chord)

from ..metrics import relative_errors
from ..records import FULL, StudyResult
from ..scenes import grid_volume, radiancemeter, sensor

TOL = 1e-4
ALBEDO = 0.8


def _medium(kind, sigma, albedo=ALBEDO):
    if kind == "homogeneous":
        return {"type": "homogeneous", "sigma_t": float(sigma), "albedo": float(albedo)}
    c = albedo
    return {"type": "tfmedium", "data": grid_volume(np.full((4, 4, 4), 0.5)),
            "transfer_function": f"0 0 0 0 0; 0.5 {c} {c} {c} {sigma}; 1 0 0 0 0"}


def _dvr(**kw):
    return {"type": "dvr", "jitter": False, "termination": 1.0, **kw}


def _footprint_case(shape, cam, res, spp, medium_kind, sigma, bg):
    """Render a constant medium in ``shape`` and compare with the footprint-averaged closed form."""
    sampler = "stratified" if spp > 1 else "independent"
    scene = mi.load_dict({"type": "scene", "integrator": _dvr(),
                          "sensor": sensor(cam, res, spp, sampler),
                          "env": {"type": "constant", "radiance": float(bg)},
                          "shape": {"type": shape, "bsdf": {"type": "null"},
                                    "interior": _medium(medium_kind, sigma)}})
    img = np.array(mi.render(scene), dtype=np.float64)[..., 0]
    chord = sphere_chord if shape == "sphere" else box_chord
    mean, std = footprint_average(scene.sensors()[0],
                                  lambda o, d: emission_absorption(ALBEDO, sigma * chord(o, d), bg),
                                  sub=16 if spp > 1 else 2)
    tol = TOL * np.abs(mean) + 5 * std / np.sqrt(spp) + 1e-7
    return img, mean, tol


def _explicit_rays_case(scene, o, d, ref):
    L = render_rays(scene, o, d)[:, 0]
    return L, ref, TOL * np.abs(ref) + 1e-7


def _slab_scene():
    cubes = {}
    for name, (z, sigma, albedo) in {"near": (1.2, 2.0, 0.9), "mid": (0.0, 0.3, 0.5),
                                     "far": (-1.2, 5.0, 0.1)}.items():
        cubes[name] = {"type": "cube", "bsdf": {"type": "null"},
                       "to_world": mi.ScalarTransform4f().translate([0, 0, z]) @ mi.ScalarTransform4f().scale([1, 1, 0.5]),
                       "interior": _medium("homogeneous", sigma, albedo)}
    return mi.load_dict({"type": "scene", "integrator": _dvr(), "env": {"type": "constant", "radiance": 0.4},
                         **cubes})


def _linear_density_riemann(n=16, k=0.7, step=0.07):
    """A heterogeneous ramp sigma = k (z + 1) (clamped in the half voxels at both ends): dvr with
    jitter off must equal the closed form of the classical Riemann sum at its known sample points."""
    z = -1 + (np.arange(n) + 0.5) * 2 / n
    ramp = np.broadcast_to((z + 1)[:, None, None], (n, n, n))
    scene = mi.load_dict({"type": "scene", "integrator": _dvr(step_size=step),
                          "env": {"type": "constant", "radiance": 0.5},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "heterogeneous", "albedo": ALBEDO, "scale": k,
                                                "sigma_t": grid_volume(ramp)}}})
    rng = np.random.default_rng(1)
    o = np.stack([rng.uniform(-0.9, 0.9, 32), rng.uniform(-0.9, 0.9, 32), np.full(32, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (32, 1))
    t = 3.0 + np.arange(int(np.ceil(2 / step))) * step         # enters at t = 3, exits at 5
    h = np.minimum(step, 5.0 - t)
    zc = np.clip(4.0 - t, z[0], z[-1])
    tau = np.sum(k * (zc + 1) * h)
    return scene, o, d, np.full(32, emission_absorption(ALBEDO, tau, 0.5))


def _sphere_from_centre():
    scene = mi.load_dict({
        "type": "scene", "integrator": _dvr(),
        "fog": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0, "id": "fog"},
        "sensor": radiancemeter([0, 0, 0], [0.3, -0.5, 0.8], medium="fog"),
        "env": {"type": "constant", "radiance": 1.0},
        "sphere": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})
    L = np.array(mi.render(scene), dtype=np.float64)[0, 0, :1]
    # dvr starts a radiancemeter's ray at the sensor itself (Mitsuba's own ray starts 8.9e-5 past
    # it): a chord of 1, e^-1 exactly
    ref = np.full(1, np.exp(-1.0))
    return L, ref, TOL * ref


def cases(mode):
    sigmas = [1e-3, 0.1, 1.0, 10.0, 50.0] if mode == FULL else [1e-3, 1.0, 50.0]
    bgs = [0.0, 0.5, 2.0] if mode == FULL else [0.5]
    for medium_kind in ("homogeneous", "tfmedium"):
        for sigma in sigmas:
            for bg in bgs:
                yield (f"cube, orthographic, edges on pixel edges, {medium_kind}, sigma {sigma:g}, bg {bg:g}",
                       lambda mk=medium_kind, s=sigma, b=bg: _footprint_case("cube", "orthographic", 48, 1, mk, s, b))
    for sigma in sigmas:
        yield (f"cube, orthographic, pixels straddle edges, sigma {sigma:g}",
               lambda s=sigma: _footprint_case("cube", "orthographic", 20, 256, "homogeneous", s, 0.5))
        for cam in ("perspective", "orthographic"):
            for medium_kind in ("homogeneous", "tfmedium"):
                yield (f"sphere, {cam}, pixel footprints, {medium_kind}, sigma {sigma:g}",
                       lambda c=cam, mk=medium_kind, s=sigma: _footprint_case("sphere", c, 20, 256, mk, s, 0.5))
    rng = np.random.default_rng(0)
    o = np.stack([rng.uniform(-0.95, 0.95, 48), rng.uniform(-0.95, 0.95, 48), np.full(48, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (48, 1))
    ref = slabs_radiance([0.9, 0.5, 0.1], [2.0, 0.3, 5.0], [1.0, 1.0, 1.0], 0.4)
    yield ("three slabs in a row (piecewise constant), explicit rays",
           lambda: _explicit_rays_case(_slab_scene(), o, d, np.full(48, ref)))
    yield ("linear density (heterogeneous ramp), equals the Riemann sum's closed form",
           lambda: _explicit_rays_case(*_linear_density_riemann()))
    yield ("absorption-only unit sphere seen from its centre (e^-1), sensor medium", _sphere_from_centre)


def run(mode, progress=None, out_dir=None):
    res = StudyResult("analytic", "Analytic suite: dvr against closed forms")
    header = ["case", "max rel. error", "RMS rel. error", "worst pixel", "tolerance there", "pass"]
    rows, worst_all = [], 0.0
    for name, case in cases(mode):
        img, ref, tol = case()
        err = relative_errors(img, ref)
        i = int(np.argmax(err / (tol / np.maximum(np.abs(ref), 1e-12))))
        worst = np.unravel_index(i, np.shape(err))
        ok = bool(np.all(np.abs(img - ref) <= tol))
        exact = tol <= TOL * np.abs(ref) + 1e-7 + 1e-15     # pixels not straddling an edge
        worst_all = max(worst_all, float(err[exact].max()) if np.any(exact) else 0.0)
        rows.append([name, float(err.max()), float(np.sqrt(np.mean(err ** 2))), list(map(int, worst)),
                     float(np.ravel(tol / np.maximum(np.abs(ref), 1e-12))[i]), ok])
        res.check(name, float(np.max(np.abs(img - ref) - tol)), 0.0, ok,
                  "largest |error| - tolerance over pixels (<= 0 passes)")
        if progress:
            progress(name)
    res.tables["analytic"] = (header, rows)
    res.data["max_rel_error_exact_pixels"] = worst_all
    res.data["cases"] = len(rows)
    return res


def count(mode):
    return sum(1 for _ in cases(mode))
