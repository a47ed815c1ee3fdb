"""Study: error of dvr against step size, with and without jitter, on heterogeneous data.

The scene is the Marschner-Lobb signal on a grid through an emission-absorption transfer
function, rendered along the pixel-centre rays of an oblique camera. The reference is the
independent float64 integrator (:mod:`dvr_mi.validation.reference_integrator`), first checked against the
closed forms. Errors: relative RMSE of the linear radiance, and the mean CIEDE2000 difference of
the sRGB images. With jitter, each step size is rendered with two seeds: their difference gives
the noise, and the bias is sqrt(RMSE^2 - noise^2); the order is fitted where the bias dominates.
"""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.reference_integrator import AnalyticField, DirectOptics, GridField, TFOptics, reference_radiance
from dvr_mi.validation.references import box_chord, emission_absorption, linear_density_depth
from dvr_mi.classification.transfer_function import parse_inline

from ..metrics import fit_order, mean_ciede2000, relative_rmse
from ..plots import finish_axes, save_figure, subplots
from ..records import FULL, StudyResult
from ..scenes import grid_volume, pixel_centre_rays, sensor

TF = "0 0 0 0 0; 0.3 0.1 0.2 0.6 0.5; 0.5 1 0.8 0.3 6; 0.7 0.6 0.2 0.05 0.5; 1 0 0 0 0"
BACKGROUND = 0.2

#: Accepted fitted orders: first order for the plain (left) Riemann sum with jitter off.
ORDER_JITTER_OFF = (0.8, 1.3)
#: With jitter (stratified over the samples of a ray) the per-step optical depth is unbiased and
#: the remaining bias is second order (measured 2.09 in quick mode).
ORDER_JITTER_ON = (1.7, 2.5)


def reference_self_check():
    """The reference integrator against closed forms: constant grid, linear analytic density."""
    rng = np.random.default_rng(0)
    o = np.stack([rng.uniform(-0.9, 0.9, 256), rng.uniform(-0.9, 0.9, 256), np.full(256, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (256, 1)) + rng.normal(0, 0.1, (256, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tf = parse_inline("0 0 0 0 0; 0.5 0.8 0.8 0.8 3; 1 0 0 0 0")
    L, _, _ = reference_radiance(GridField(np.full((6, 6, 6), 0.5), (-1,) * 3, (1,) * 3), TFOptics(tf), o, d, 0.5)
    e_const = np.max(np.abs(L[:, 0] / emission_absorption(0.8, 3 * box_chord(o, d), 0.5) - 1))
    k = 0.9
    lin = AnalyticField(lambda x, y, z: k * (z + 1), (-1,) * 3, (1,) * 3, pieces=4)
    o1, d1 = o.copy(), np.tile([0, 0, -1.0], (256, 1))
    L, _, _ = reference_radiance(lin, DirectOptics(1.0, (0.3, 0.3, 0.3)), o1, d1, 0.5)
    e_lin = np.max(np.abs(L[:, 0] / emission_absorption(0.3, linear_density_depth(2 * k, -k, 2.0), 0.5) - 1))
    return float(e_const), float(e_lin)


def run(mode, progress=None, out_dir=None):
    res = StudyResult("convergence", "Convergence: error against step size")
    n = 64 if mode == FULL else 32
    img_res = 64 if mode == FULL else 32
    spp = 256 if mode == FULL else 64   # stratified jitter offsets per ray
    factors = [2, 1, 0.5, 0.25, 0.125, 0.0625] if mode == FULL else [2, 1, 0.5, 0.25, 0.125]

    e_const, e_lin = reference_self_check()
    res.check("reference integrator vs closed form (constant grid)", e_const, 1e-9)
    res.check("reference integrator vs closed form (linear density)", e_lin, 1e-9)
    if progress:
        progress("reference self-check")

    grid = marschner_lobb_grid(n)
    tf = parse_inline(TF)
    scene = mi.load_dict({"type": "scene", "sensor": sensor("perspective_oblique", img_res),
                          "env": {"type": "constant", "radiance": BACKGROUND},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(grid),
                                                "transfer_function": TF}}})
    o, d = pixel_centre_rays(scene.sensors()[0])
    ref, _, ref_err = reference_radiance(GridField(grid, (-1,) * 3, (1,) * 3), TFOptics(tf), o, d, BACKGROUND)
    res.data["reference_error_estimate"] = ref_err
    res.check("reference integrator converged (error estimate)", ref_err, 1e-7)
    if progress:
        progress("reference image")

    voxel = 2.0 / n
    shape = (img_res, img_res, 3)
    rows, curves = [], {"jitter off": [], "jitter on": []}
    for f in factors:
        step = voxel * f
        det = render_rays(scene, o, d, integrator=mi.load_dict(
            {"type": "dvr", "jitter": False, "termination": 1.0, "step_size": step}))
        integ = mi.load_dict({"type": "dvr", "jitter": True, "termination": 1.0, "step_size": step})
        j1 = render_rays(scene, o, d, spp=spp, seed=1, integrator=integ, sampler="stratified")
        j2 = render_rays(scene, o, d, spp=spp, seed=2, integrator=integ, sampler="stratified")
        e_det = relative_rmse(det, ref)
        e_j = relative_rmse(0.5 * (j1 + j2), ref)
        noise = relative_rmse(j1, j2) / 2.0        # RMSE of the mean of two seeds' noise
        bias = float(np.sqrt(max(e_j ** 2 - noise ** 2, 0.0)))
        de_det = mean_ciede2000(det.reshape(shape), ref.reshape(shape))
        de_j = mean_ciede2000((0.5 * (j1 + j2)).reshape(shape), ref.reshape(shape))
        curves["jitter off"].append((step, e_det, de_det))
        curves["jitter on"].append((step, e_j, de_j, bias, noise))
        rows.append([f"{f:g} voxel ({step:.5f})", e_det, de_det, e_j, bias, noise, de_j])
        if progress:
            progress(f"step {f:g} voxel")
    header = ["step", "rel. RMSE (jitter off)", "mean dE2000 (off)", f"rel. RMSE (jitter on, 2x{spp} spp)",
              "bias (on)", "noise (on)", "mean dE2000 (on)"]
    res.tables["convergence"] = (header, rows)

    steps = [c[0] for c in curves["jitter off"]]
    order_off = fit_order(steps, [c[1] for c in curves["jitter off"]])
    on = [(c[0], c[3]) for c in curves["jitter on"] if c[3] > 2 * c[4]]
    order_on = fit_order([s for s, _ in on], [b for _, b in on]) if len(on) >= 2 else float("nan")
    order_de_off = fit_order(steps, [c[2] for c in curves["jitter off"]])
    res.data.update({"order_jitter_off": order_off, "order_jitter_on": order_on,
                     "order_ciede2000_jitter_off": order_de_off, "points_used_jitter_on": len(on),
                     "curves": curves, "grid": n, "image": img_res, "spp": spp})
    lo, hi = ORDER_JITTER_OFF
    res.check("fitted order, jitter off (relative RMSE)", order_off, hi, lo <= order_off <= hi,
              f"accepted range [{lo}, {hi}]")
    lo, hi = ORDER_JITTER_ON
    res.check("fitted order of the bias, jitter on", order_on, hi,
              bool(np.isfinite(order_on) and lo <= order_on <= hi),
              f"accepted range [{lo}, {hi}] ({len(on)} points where bias > 2 x noise)")
    if out_dir:
        res.figures.append(_plot(curves, order_off, order_on, out_dir))
    return res


def _plot(curves, order_off, order_on, out_dir):
    fig, ax = subplots(2)
    s = np.array([c[0] for c in curves["jitter off"]])
    ax[0].loglog(s, [c[1] for c in curves["jitter off"]], "o-", label=f"jitter off (order {order_off:.2f})")
    ax[0].loglog(s, [c[1] for c in curves["jitter on"]], "s-", label="jitter on, total")
    ax[0].loglog(s, [max(c[3], 1e-12) for c in curves["jitter on"]], "s--", label=f"jitter on, bias (order {order_on:.2f})")
    ax[0].loglog(s, [c[4] for c in curves["jitter on"]], ":", color="grey", label="jitter on, noise")
    finish_axes(ax[0], "step size (world units)", "relative RMSE")
    ax[1].loglog(s, [c[2] for c in curves["jitter off"]], "o-", label="jitter off")
    ax[1].loglog(s, [c[2] for c in curves["jitter on"]], "s-", label="jitter on")
    finish_axes(ax[1], "step size (world units)", "mean CIEDE2000")
    return save_figure(fig, out_dir, "convergence.png",
                       "dvr convergence on Marschner-Lobb (reference: float64 integrator)")


def count(mode):
    return 2 + (6 if mode == FULL else 5)
