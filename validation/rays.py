"""Run an integrator on explicit rays (no camera): for per-ray checks, references and timings.

Works for the ``dvr`` plugin (and Mitsuba's other Python AD integrators) and for C++ sampling
integrators such as ``volpath``, so both can be evaluated on exactly the same rays.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

from dvr_mi.core.constants import owned_floats


def as_traced(origins, directions):
    """(o, d) as float64 arrays (N, 3) holding exactly the float32 rays :func:`trace_rays`
    traces (directions normalised in float64 unless unit already, then rounded): what a float64 reference must
    integrate along to be compared ray by ray to float32 at 1e-6 (a direction off by a rounding
    unit moves the far end of a 500-unit ray by 3e-5).

    Worked numbers: the direction (1, 1, 0) becomes (0.70710677, 0.70710677, 0), float32's."""
    o = np.asarray(origins, np.float32).reshape(-1, 3).astype(np.float64)
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    # idempotent: a direction already unit to float32's precision is kept as it is (normalising
    # it again in float64 can move it by a rounding unit, which on a ray grazing a narrow band
    # changed its radiance by 2.4e-5, measured)
    d = np.where(np.abs(n - 1.0) <= 1e-6, d, d / n).astype(np.float32).astype(np.float64)
    return o, d


def trace_rays(scene, origins, directions, spp: int = 1, seed: int = 0, integrator=None,
               sampler: str = "independent"):
    """Radiance of each ray (origins, directions: (N, 3); directions are normalised), spp
    samples per ray, as an unevaluated ``mi.Spectrum`` of width N * spp (ray-major).

    ``sampler="stratified"`` stratifies each ray's spp random numbers (e.g. the jitter offsets)."""
    if mi.is_spectral:
        raise NotImplementedError("trace_rays: spectral variants are not supported; use rgb or mono")
    integrator = integrator or scene.integrator()
    o, d = (np.repeat(v.astype(np.float32), spp, axis=0) for v in as_traced(origins, directions))
    sampler = mi.load_dict({"type": sampler, "sample_count": spp})
    sampler.set_samples_per_wavefront(spp)
    sampler.seed(seed, len(o))
    origin = mi.Point3f(*[owned_floats(o[:, i]) for i in range(3)])
    direction = mi.Vector3f(*[owned_floats(d[:, i]) for i in range(3)])
    ray = mi.RayDifferential3f(mi.Ray3f(origin, direction))
    if hasattr(integrator, "sample_rays"):          # Python AD integrators (dvr, prbvolpath)
        L, _, _, _ = integrator.sample(dr.ADMode.Primal, scene, sampler, ray, None, None, mi.Bool(True))
    else:                                           # C++ sampling integrators (volpath, ...)
        L, _, _ = integrator.sample(scene, sampler, ray, None, mi.Bool(True))
    return L


def render_rays(scene, origins, directions, spp: int = 1, seed: int = 0, integrator=None,
                sampler: str = "independent"):
    """:func:`trace_rays` averaged over the spp samples, as a float64 array (N, channels)."""
    L = trace_rays(scene, origins, directions, spp, seed, integrator, sampler)
    out = np.stack([np.array(L[i], dtype=np.float64) for i in range(len(L))], axis=1)
    return out.reshape(-1, spp, out.shape[-1]).mean(axis=1)
