"""Study: shading normals against the analytic gradient of the Marschner-Lobb signal.

The gradient of the Marschner-Lobb field sampled on N^3 grids, estimated by dvr's two modes
(``precomputed``: central differences at the voxel centres, trilinearly interpolated;
``on_the_fly``: central differences of the interpolated field at the point), is compared with the
exact gradient at random points of [-0.7, 0.7]^3; the mean angular error is fitted against the
voxel size. Central differences of a smooth field are second order once the signal is resolved.
"""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from dvr_mi.media.normals import GRADIENT_MODES
from dvr_mi.volumes.marschner_lobb import marschner_lobb_gradient
from dvr_mi.media.scene_media import SceneMedia

from ..metrics import fit_order
from ..plots import finish_axes, save_figure, subplots
from ..records import FULL, StudyResult

ORDER = (1.8, 2.6)


def angular_errors(mode, n, p):
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
        "type": "tfmedium", "filename": f"marschner-lobb:{n}", "transfer_function": "0 1 1 1 1"}}})
    media = SceneMedia(scene)
    media.prepare_gradients(mode)
    g, _ = media.gradient(mi.UInt32(0), mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)]), mode, mi.Bool(True))
    g = np.stack([np.array(g[i], np.float64) for i in range(3)], 1)
    ga = marschner_lobb_gradient(p[:, 0], p[:, 1], p[:, 2])
    cos = np.sum(g * ga, 1) / (np.linalg.norm(g, axis=1) * np.linalg.norm(ga, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def grids(mode):
    return [48, 64, 96, 128, 192, 256] if mode == FULL else [64, 96, 128]


def run(mode, progress=None, out_dir=None):
    res = StudyResult("normals", "Normals: gradient estimates against the analytic Marschner-Lobb gradient")
    p = np.random.default_rng(0).uniform(-0.7, 0.7, (20000, 3))
    ns = grids(mode)
    curves, rows = {}, []
    for gm in GRADIENT_MODES:
        errs = []
        for n in ns:
            a = angular_errors(gm, n, p)
            errs.append(float(a.mean()))
            rows.append([gm, n, float(a.mean()), float(np.percentile(a, 95))])
            if progress:
                progress(f"{gm} {n}^3")
        order = fit_order(2.0 / np.array(ns), errs)
        curves[gm] = (errs, order)
        res.check(f"{gm}: fitted order of the mean angular error", order, ORDER[1],
                  ORDER[0] <= order <= ORDER[1], f"accepted range {list(ORDER)}")
        res.data[gm] = {"grids": ns, "mean_deg": errs, "order": order}
    res.tables["normals"] = (["gradient", "grid", "mean angle (deg)", "95th percentile (deg)"], rows)
    if out_dir:
        fig, ax = subplots(1)
        for gm, style in zip(GRADIENT_MODES, ("o-", "s--")):
            errs, order = curves[gm]
            ax[0].loglog(2.0 / np.array(ns), errs, style, label=f"{gm} (order {order:.2f})")
        finish_axes(ax[0], "voxel size", "mean angular error (degrees)")
        res.figures.append(save_figure(fig, out_dir, "normals.png", "Normals on Marschner-Lobb"))
    return res


def count(mode):
    return len(GRADIENT_MODES) * len(grids(mode))
