"""Study: the numerical stress sweep (the fast cases are in tests/test_stability.py).

Every case renders explicit rays in float32 and compares them with a float64 closed form; the
table gives, per category, the cases tried, the largest relative error and the count of
non-finite results (which must be 0).
"""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.references import box_chord, emission_absorption

from ..records import FULL, StudyResult

TOL = 1e-4
#: Long rays: the emitted colour and the optical depth are compensated sums, held to 1e-5.
STEPS_TOL = 1e-5


def bound_of(category):
    if category.startswith("termination"):
        return 1.0                    # error / its bias bound
    return STEPS_TOL if category.startswith("steps per ray") else TOL


def _scene(sigma, scale=1.0, step=None, albedo=0.8, medium=None, **integ):
    d = {"type": "dvr", "jitter": False, "termination": 1.0, "max_steps": 1 << 26, **integ}
    if step is not None:
        d["step_size"] = step
    return mi.load_dict({"type": "scene", "integrator": d, "env": {"type": "constant", "radiance": 0.5},
                         "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale(scale),
                                  "interior": medium or {"type": "homogeneous", "sigma_t": float(sigma), "albedo": albedo}}})


def _rays(n, scale=1.0, seed=0, spread=0.05):
    rng = np.random.default_rng(seed)
    o = np.stack([rng.uniform(-0.95, 0.95, n), rng.uniform(-0.95, 0.95, n), np.full(n, 4.0)], 1) * scale
    d = np.tile([0, 0, -1.0], (n, 1)) + rng.normal(0, spread, (n, 3))
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def cases(mode):
    depths = np.logspace(-9, 4, 14 if mode == FULL else 6)
    for tau_step in depths:                                   # optical depth per step
        yield "optical depth per step 1e-9..1e4", dict(sigma=tau_step / 0.02, step=0.02)
    for total in np.logspace(-7, 5, 13 if mode == FULL else 5):   # total optical depth over D = 2
        yield "total optical depth 1e-7..1e5", dict(sigma=total / 2.0, step=0.05)
    for n in ([1e3, 1e4, 1e5, 1e6] if mode == FULL else [1e3, 1e5]):   # steps on one ray
        yield "steps per ray 1e3..1e6", dict(sigma=1e-3, step=2.0 / n, n_rays=2)
    for sigma in (0.7, 7.0):         # the emitted colour over long rays (a compensated sum)
        for n in ([1e5, 1e6, 1e7] if mode == FULL else [1e5, 1e7]):
            yield "steps per ray 1e5..1e7, sigma 0.7 and 7", dict(sigma=sigma, step=2.0 / n, n_rays=2)
    for scale in [1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4, 1e6] if mode == FULL else [1e-6, 1.0, 1e6]:
        yield "world scale 1e-6..1e6", dict(sigma=1.3 / scale, scale=scale, step=0.01 * scale)
    for term in [0.5, 0.9, 0.99, 0.999]:
        yield "termination 0.5..1 (bias bound)", dict(sigma=3.0, step=0.01, termination=term)


def run(mode, progress=None, out_dir=None):
    res = StudyResult("stress", "Numerical stress sweep (float32 against float64 closed forms)")
    table = {}
    for category, c in cases(mode):
        scale = c.pop("scale", 1.0)
        n_rays = c.pop("n_rays", 64)
        sigma = c.pop("sigma")
        term = c.get("termination", 1.0)
        o, d = _rays(n_rays, scale)
        L = render_rays(_scene(sigma, scale=scale, **c), o, d)[:, 0]
        ref = emission_absorption(0.8, sigma * box_chord(o, d, (-scale,) * 3, (scale,) * 3), 0.5)
        finite = np.isfinite(L)
        if term < 1.0:       # early termination: error / its bound (1 - termination) x max radiance behind
            err = float(np.max(np.abs(L - ref)) / ((1 - term) * 0.8))
        else:
            err = float(np.max(np.abs(L - ref) / np.abs(ref))) if finite.all() else float("inf")
        row = table.setdefault(category, [0, 0.0, 0])
        row[0] += 1
        row[1] = max(row[1], err)
        row[2] += int((~finite).sum())
        if progress:
            progress(category)
    rows = []
    for category, (n, err, bad) in table.items():
        bound = bound_of(category)
        ok = err <= bound and bad == 0
        rows.append([category, n, err, bound, bad, ok])
        res.check(f"{category}: max error", err, bound, ok, f"{bad} non-finite results")
    res.tables["stress"] = (["category", "cases", "max rel. error (termination: error / bias bound)", "bound",
                             "NaN/Inf", "pass"], rows)
    res.data["cases"] = sum(r[1] for r in rows)
    return res


def count(mode):
    return sum(1 for _ in cases(mode))
