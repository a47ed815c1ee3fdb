"""Study: run time against error for dvr (step sizes, jitter off/on) and volpath (spp).

On the absorption-only scenes, and on a single-scattering scene (volpath with max_depth = 2),
both integrators run on the same pixel-centre rays of the camera (:func:`dvr_mi.validation.rays.trace_rays`),
timed in this process after compilation (median of repeats), and are compared with a reference:
the float64 reference integrator for absorption, dvr converged for single scattering. The speed-up at equal error is the ratio of the
times each needs to reach a target relative RMSE (1e-3), read off the log-log curves by linear
interpolation, or extrapolated from the last three points (marked) when a sweep stops short.
"""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from dvr_mi.validation.rays import trace_rays

from ..metrics import relative_rmse
from ..plots import finish_axes, save_figure, subplots
from ..records import FULL, StudyResult
from ..scenes import AbsorptionScene, ScatterScene, pixel_centre_rays
from ..timing import machine_info, timed

TARGET = 1e-3


def _to_numpy(L):
    return np.stack([np.array(L[i], dtype=np.float64) for i in range(len(L))], axis=1)


def time_at(errors, times, target=TARGET, monte_carlo=False):
    """Time to reach ``target`` error on a log-log curve: (time, extrapolated?). Outside the
    measured range a Monte Carlo method is extrapolated with its asymptotic rate, time ~ error^-2
    (geometric mean over its three most accurate points); a deterministic one with the slope of
    its last three points."""
    e, t = np.log(np.asarray(errors)), np.log(np.asarray(times))
    order = np.argsort(e)
    e, t = e[order], t[order]
    lt = np.log(target)
    if e[0] <= lt <= e[-1]:
        return float(np.exp(np.interp(lt, e, t))), False
    ends = slice(0, 3) if lt < e[0] else slice(-3, None)
    if monte_carlo:
        return float(np.exp(np.mean(t[ends] + 2.0 * (e[ends] - lt)))), True
    slope, icpt = np.polyfit(e[ends], t[ends], 1)
    return float(np.exp(icpt + slope * lt)), True


def sweep(scene_obj, scene, o, d, integrators, repeats, progress):
    """[(label, parameter, time s, error)] for each (label, parameter, integrator dict, spp, sampler)."""
    ref = scene_obj.reference(o, d)
    out = []
    for label, param, integ, spp, sampler in integrators:
        integrator = mi.load_dict(integ)
        med, _, L = timed(lambda: trace_rays(scene, o, d, spp, 7, integrator, sampler), repeats)
        img = _to_numpy(L).reshape(-1, spp, 3).mean(axis=1)
        out.append((label, param, med, relative_rmse(img, ref)))
        if progress:
            progress(f"{scene_obj.name}: {label} {param}")
    return out


class _Absorption(AbsorptionScene):
    dvr = {"type": "dvr"}
    volpath = {"type": "volpath", "max_depth": 64}
    reference_kind = "float64 reference integrator"

    def reference(self, o, d):
        return super().reference(o, d)[0]


class _SingleScatter(ScatterScene):
    """Single scattering: no closed form or float64 reference here, so the reference is dvr
    itself converged (1/16 voxel, 64 stratified jitter offsets), which the volpath z-test
    study validates."""
    dvr = {"type": "dvr", "shading": "single_scatter"}
    volpath = {"type": "volpath", "max_depth": 2}
    reference_kind = "dvr converged (1/16 voxel, 64 spp), validated against volpath"

    @property
    def voxel(self):
        return 2.0 / self.n

    def reference(self, o, d):
        scene = self.scene(dict(self.dvr), 1)
        integ = mi.load_dict(dict(self.dvr, step_size=self.voxel / 16, termination=1.0))
        return _to_numpy(trace_rays(scene, o, d, 64, 99, integ, "stratified")).reshape(-1, 64, 3).mean(axis=1)


def configs(scene_obj, mode):
    factors = [2, 1, 0.5, 0.25, 0.125, 0.0625] if mode == FULL else [2, 1, 0.5, 0.25]
    spps = [1, 4, 16, 64, 256, 1024] if mode == FULL else [1, 4, 16, 64]
    out = []
    for f in factors:
        out.append(("dvr, jitter off", f"{f:g} voxel", dict(scene_obj.dvr, jitter=False, termination=1.0,
                                                             step_size=scene_obj.voxel * f), 1, "independent"))
    for f in factors:
        out.append(("dvr, jitter on, 4 spp", f"{f:g} voxel", dict(scene_obj.dvr, termination=1.0,
                                                                   step_size=scene_obj.voxel * f), 4, "stratified"))
    for spp in spps:
        out.append(("volpath", f"{spp} spp", scene_obj.volpath, spp, "independent"))
    return out


def scenes(mode):
    return [_Absorption("tfmedium", 4.0, 32), _Absorption("heterogeneous", 4.0, 32),
            _SingleScatter("heterogeneous", "directional")]


def run(mode, progress=None, out_dir=None):
    res = StudyResult("time_error", "Run time against error: dvr and volpath")
    img_res = 128 if mode == FULL else 32
    repeats = 5 if mode == FULL else 3
    img_res_for = lambda sc: img_res if isinstance(sc, _Absorption) else img_res // 2  # noqa: E731
    rows, curves = [], {}
    for sc in scenes(mode):
        scene = sc.scene(dict(sc.dvr), img_res_for(sc))
        o, d = pixel_centre_rays(scene.sensors()[0])
        pts = sweep(sc, scene, o, d, configs(sc, mode), repeats, progress)
        curves[sc.name] = pts
        at = {}
        for label in dict.fromkeys(p[0] for p in pts):
            sel = [p for p in pts if p[0] == label]
            at[label] = time_at([p[3] for p in sel], [p[2] for p in sel], monte_carlo=label == "volpath")
        best_dvr = min((v for k, v in at.items() if k.startswith("dvr")), key=lambda v: v[0])
        speedup = at["volpath"][0] / best_dvr[0]
        for label, (t, extrap) in at.items():
            rows.append([sc.name, label, t, "extrapolated" if extrap else "measured",
                         at["volpath"][0] / t if not label.startswith("volpath") else 1.0])
        res.data[sc.name] = {"points": [list(p) for p in pts], "reference": sc.reference_kind,
                             "time_at_target": {k: {"seconds": v[0], "extrapolated": v[1]} for k, v in at.items()},
                             "speedup_at_target": speedup}
        res.check(f"{sc.name}: dvr reaches {TARGET:g} relative RMSE faster than volpath", 1.0 / speedup, 1.0,
                  speedup > 1.0, f"speed-up {speedup:.1f}x (value: dvr time / volpath time)")
    res.tables["time_at_target"] = (["scene", "method", f"time to {TARGET:g} rel. RMSE (s)", "", "speed-up vs volpath"], rows)
    res.data["machine"] = machine_info()
    res.data["target"] = TARGET
    res.data["rays"] = img_res * img_res
    if out_dir:
        res.figures.append(_plot(curves, out_dir))
    return res


def _plot(curves, out_dir):
    fig, axes = subplots(len(curves))
    for ax, (name, pts) in zip(axes, curves.items()):
        for label, style in (("dvr, jitter off", "o-"), ("dvr, jitter on, 4 spp", "s-"), ("volpath", "^-")):
            sel = [p for p in pts if p[0] == label]
            ax.loglog([p[2] for p in sel], [p[3] for p in sel], style, label=label)
            for p in sel:
                ax.annotate(p[1], (p[2], p[3]), fontsize=6, alpha=0.7)
        ax.axhline(TARGET, color="grey", ls=":", lw=1)
        finish_axes(ax, "wall time (s, median)", "relative RMSE vs float64 reference", name)
    return save_figure(fig, out_dir, "time_vs_error.png")


def count(mode):
    return len(scenes(mode)) * len(configs(scenes(mode)[0], mode))
