"""Study: dvr's gradients against Mitsuba's ``prbvolpath`` on the same scenes.

Absorption-only Marschner-Lobb as a ``heterogeneous`` medium (albedo 0) under a constant
environment: both integrators estimate the gradient of the mean image with respect to the
medium's sigma_t grid, ``prbvolpath`` by path replay (unbiased, noisy: K seeds averaged), ``dvr`` by
its replay adjoint at 1/8 voxel with jitter (K/4 seeds; its bias is second order). Compared along
nine directions of the grid: the data itself (the derivative with respect to a density scale at
1; Mitsuba's ``scale`` is not a differentiable parameter) and the indicator of each octant of the
grid. Per direction a z-score (dvr - prbvolpath) / sqrt(se_dvr^2 + se_prb^2) with both standard
errors from the seeds; the scene passes when every |z| is below the Bonferroni bound of a
two-sided test at alpha = 0.01 over the nine directions, and the mean z is consistent with 0.
The bias (prbvolpath - dvr) of the scale derivative is reported relative, with its 95 % interval.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi
from scipy import stats

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid

from ..plots import finish_axes, save_figure, subplots
from ..records import FULL, StudyResult
from ..scenes import grid_volume, sensor

ALPHA = 0.01
KEY = "cube.interior_medium.sigma_t.data"
N = 32


def directions(n=N):
    """name -> direction over the (Z, Y, X) grid: the data (a density scale), the 8 octants."""
    data = marschner_lobb_grid(n).astype(np.float64)
    out = {"density scale": data}
    h = n // 2
    for z in (0, 1):
        for y in (0, 1):
            for x in (0, 1):
                v = np.zeros((n, n, n))
                v[z * h:(z + 1) * h, y * h:(y + 1) * h, x * h:(x + 1) * h] = 1.0
                out[f"octant {'-+'[x]}{'-+'[y]}{'-+'[z]}"] = v
    return out


def scene(integrator, scale, res, spp):
    return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor("perspective_oblique", res, spp),
                         "env": {"type": "constant", "radiance": 1.0},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                                               "sigma_t": grid_volume(marschner_lobb_grid(N))}}})


def gradient(sc, seed):
    """d mean(image) / d sigma_t grid, one render (primal seed, gradient seed apart)."""
    params = mi.traverse(sc)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(sc, params, seed=seed, seed_grad=seed + 1_000_003)
    dr.backward(dr.mean(img, axis=None))
    g = np.array(dr.grad(params[KEY]).array, np.float64)
    dr.disable_grad(params[KEY])
    params.update()
    return g


def projections(sc, seeds, dirs):
    """(K, directions) directional derivatives, one row per seed."""
    V = np.stack([v.ravel() for v in dirs.values()], 1)
    return np.stack([gradient(sc, s) @ V for s in seeds])


def run(mode, progress=None, out_dir=None):
    res = StudyResult("gradients", "Gradients against prbvolpath (absorption, z-tests per direction)")
    img_res, spp = (24, 16) if mode == FULL else (16, 16)
    K = 128 if mode == FULL else 32
    scales = [1.0, 4.0] if mode == FULL else [2.0]
    dirs = directions()
    rows, plot = [], {}
    bound = stats.norm.isf(ALPHA / 2 / len(dirs))
    for scale in scales:
        name = f"heterogeneous, scale {scale:g}"
        prb = projections(scene({"type": "prbvolpath", "max_depth": 64}, scale, img_res, spp), range(K), dirs)
        dv = projections(scene({"type": "dvr", "step_size": 2.0 / N / 8, "termination": 1.0}, scale, img_res, spp),
                         range(10_000, 10_000 + K // 4), dirs)
        m_p, m_d = prb.mean(0), dv.mean(0)
        se = np.sqrt(prb.var(0, ddof=1) / len(prb) + dv.var(0, ddof=1) / len(dv))
        z = (m_p - m_d) / np.maximum(se, 1e-300)
        rel_bias, rel_ci = (m_p[0] - m_d[0]) / abs(m_p[0]), 1.96 * se[0] / abs(m_p[0])
        res.check(f"{name}: largest |z| over {len(dirs)} directions", float(np.max(np.abs(z))), float(bound),
                  detail="two-sided, Bonferroni at alpha = 0.01")
        res.check(f"{name}: mean z consistent with 0", abs(float(z.mean())), 4.0 / np.sqrt(len(z)))
        res.data[name] = {"directions": list(dirs), "dvr": m_d.tolist(), "prbvolpath": m_p.tolist(),
                          "se": se.tolist(), "z": z.tolist(), "relative_bias_scale": float(rel_bias),
                          "relative_ci95_scale": float(rel_ci), "K_prbvolpath": K, "K_dvr": K // 4}
        rows.append([name, f"{m_d[0]:.4g}", f"{m_p[0]:.4g}", rel_bias, rel_ci, float(np.max(np.abs(z))),
                     float(bound), bool(np.max(np.abs(z)) <= bound)])
        plot[name] = (m_d, m_p, se)
        if progress:
            progress(name)
    res.tables["gradients"] = (["scene", "dvr d/d(scale)", "prbvolpath d/d(scale)", "relative bias", "95% CI",
                                "max abs z", "bound", "pass"], rows)
    if out_dir:
        fig, axes = subplots(len(plot), width=6.0)
        for ax, (name, (m_d, m_p, se)) in zip(axes, plot.items()):
            x = np.arange(len(m_d))
            ax.errorbar(x - 0.1, m_p, yerr=1.96 * se, fmt="o", label="prbvolpath (95 % CI of the difference)")
            ax.plot(x + 0.1, m_d, "s", label="dvr")
            ax.set_xticks(x, list(dirs), rotation=60, fontsize=7)
            finish_axes(ax, "direction", "d mean(image) / d direction", name)
        res.figures.append(save_figure(fig, out_dir, "gradients.png", "Directional derivatives: dvr against prbvolpath"))
    return res


def count(mode):
    return 2 if mode == FULL else 1
