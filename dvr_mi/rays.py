"""Run the scene's integrator on explicit rays (no camera): for per-ray checks and references."""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi


def render_rays(scene, origins, directions, spp: int = 1, seed: int = 0, integrator=None):
    """Radiance along each ray (origins, directions: (N, 3) arrays; directions are normalised),
    averaged over ``spp`` samples (jitter), as a float64 array (N, channels).

    Only rgb and mono variants (spectral rays would need sampled wavelengths).
    """
    if mi.is_spectral:
        raise NotImplementedError("render_rays: spectral variants are not supported; use rgb or mono")
    integrator = integrator or scene.integrator()
    o = np.repeat(np.asarray(origins, np.float32).reshape(-1, 3), spp, axis=0)
    d = np.repeat(np.asarray(directions, np.float64).reshape(-1, 3), spp, axis=0)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    n = len(o)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, i]) for i in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, i]) for i in range(3)]))
    L, _, _, _ = integrator.sample(dr.ADMode.Primal, scene, sampler, ray, None, None, mi.Bool(True))
    out = np.stack([np.array(L[i], dtype=np.float64) for i in range(len(L))], axis=1)
    return out.reshape(-1, spp, out.shape[-1]).mean(axis=1)
