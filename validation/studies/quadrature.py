"""Study: accuracy per unit time of the quadrature rules (riemann, preintegrated, adaptive, split).

Scenes: the Marschner-Lobb signal on a 64^3 grid (an oblique camera), the MRI head of
``mricron-data`` (181 x 217 x 181, values 0..254, seen from the front) and, in the full run, the
CT head of ``invesalius-examples`` (256 x 256 x 108, -1024..2986 HU, the shipped scene's
camera), each through a sharp
(a narrow extinction band), a moderate (tents) and a smooth (ramps) transfer function. On the
pixel-centre rays of the camera, every rule runs with jitter off and early termination off:
``riemann`` and ``preintegrated`` at steps from 2 to 1/16 voxel, ``adaptive`` at tolerances
1e-2 .. 1e-4 (its step, the largest sub-step it takes, a quarter voxel: its default), ``split`` at
tolerances 1e-1 .. 1e-6 (quick: 1e-2 .. 1e-5; its default step, one voxel). The error of a ray is
|L - L_ref| / max(L_ref, 1e-3) (largest channel), L_ref from the float64 reference integrator
along the float32 rays the integrator traces, through the volume's box as Mitsuba holds it
(float32 corners);
a rule's error is the largest over the rays (and the relative RMSE is kept too). Times are those
of the same camera at 4x the rays per axis in the full run (so that a frame's work, not the call's
overhead, is timed; the quick run times the error rays), the median of repeats after compilation
(this process, this machine). From the fronts: the fitted
orders, the time each rule needs to reach 1e-2, 1e-3 and 1e-4 (log-log interpolation; '>'
where its sweep does not reach it), and its targets in a table.

Each scene also has an absorption-only panel (the smooth ramps' extinction, colour 0: L is the
background times the transmittance): riemann, preintegrated and split as above, and Mitsuba's
``volpath`` (Monte Carlo, unbiased: its worst-ray error falls as 1/sqrt(spp)) at 1 to 256
samples per ray (quick: 1 to 16), on the same rays.
"""
from __future__ import annotations

import os

import numpy as np
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.validation.rays import as_traced, render_rays, trace_rays
from dvr_mi.validation.reference_integrator import GridField, TFOptics, reference_radiance
from dvr_mi.classification.transfer_function import parse_inline

from ..metrics import fit_order, relative_rmse
from ..plots import finish_axes, save_figure, subplots
from ..records import FULL, StudyResult
from ..scenes import pixel_centre_rays, sensor
from ..timing import timed

MRI = "/usr/share/mricron/templates/ch2.nii.gz"
CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
BACKGROUND = 0.2
TARGETS = (1e-2, 1e-3, 1e-4)
TOLERANCES = (1e-2, 1e-3, 1e-4)
SPLIT_TOLERANCES = {FULL: (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6), "quick": (1e-2, 1e-3, 1e-4, 1e-5)}
#: The tolerances at which every ray must be within 1x.
GUARANTEED = (1e-2, 1e-3, 1e-4, 1e-5)

#: volpath's samples per ray on the absorption-only panel.
VOLPATH_SPP = {FULL: (1, 4, 16, 64, 256), "quick": (1, 4, 16)}
#: The panel where the medium only absorbs (:func:`transfer_function` with ``colour=False``).
ABSORPTION = "absorption"

#: Transfer functions over the data range [0, top]: knots at fractions of it.
TF_SHAPES = {
    # a band 3/255 of the range wide (a 3-unit band of 0..255)
    "sharp": [(0, 0, 0, 0, 0), (0.55, 1, 0.6, 0.3, 0), (0.5559, 1, 0.9, 0.8, 1), (0.5618, 0.3, 0.5, 1, 0),
              (1, 0, 0, 0, 0)],
    # tents 20/255 of the range wide
    "moderate": [(0, 0, 0, 0, 0), (0.2, 0.1, 0.2, 0.6, 0), (0.2392, 0.2, 0.4, 0.9, 0.3), (0.2784, 0.3, 0.2, 0.1, 0),
                 (0.5, 0.8, 0.5, 0.3, 0), (0.5392, 1, 0.8, 0.6, 0.6), (0.5784, 0.9, 0.9, 0.9, 0), (1, 0, 0, 0, 0)],
    # ramps
    "smooth": [(0, 0, 0, 0, 0), (0.3, 0.2, 0.1, 0.1, 0), (1, 1, 0.9, 0.8, 1)],
}


def transfer_function(shape, top, sigma, bottom=0.0):
    """Inline text of a TF_SHAPES entry over [bottom, top], extinction scaled to ``sigma`` per
    world unit at its peak; :data:`ABSORPTION`: the smooth ramps' extinction with colour 0."""
    dark = shape == ABSORPTION
    return "; ".join(f"{bottom + x * (top - bottom):.6g} {0 if dark else r:g} {0 if dark else g:g} "
                     f"{0 if dark else b:g} {a * sigma:.6g}" for x, r, g, b, a in TF_SHAPES["smooth" if dark else shape])


class QuadratureScene:
    """One data set: (name, grid (Z, Y, X), world box, camera, peak extinction, the data range
    [bottom, top] the transfer functions span)."""

    def __init__(self, name, grid, lo, hi, camera, sigma, top, bottom=0.0):
        self.name, self.grid, self.lo, self.hi = name, grid, np.asarray(lo, float), np.asarray(hi, float)
        self.camera, self.sigma, self.top, self.bottom = camera, sigma, top, bottom
        self.voxel = float(np.min((self.hi - self.lo) / np.array(grid.shape[::-1])))

    def scene(self, tf_text):
        centre, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        return mi.load_dict({
            "type": "scene", "sensor": self.camera, "env": {"type": "constant", "radiance": BACKGROUND},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "to_world": mi.ScalarTransform4f().translate(centre.tolist()).scale(half.tolist()),
                     "interior": {"type": "tfmedium", "transfer_function": tf_text,
                                  "data": {"type": "gridvolume", "data": mi.TensorXf(self.grid[..., None]),
                                           "filter_type": "trilinear", "wrap_mode": "clamp",
                                           "to_world": mi.ScalarTransform4f().translate(self.lo.tolist()).scale(
                                               (self.hi - self.lo).tolist())}}}})


def scenes(mode):
    res = 48 if mode == FULL else 24
    n = 64
    ml = QuadratureScene("marschner-lobb", marschner_lobb_grid(n).astype(np.float32), (-1,) * 3, (1,) * 3,
                         sensor("perspective_oblique", res), sigma=40.0, top=1.0)
    out = [ml]
    if os.path.exists(MRI):
        from dvr_mi.volumes.files import load_volume
        v = load_volume(MRI)
        cam = {"type": "perspective", "fov": 30,
               "to_world": mi.ScalarTransform4f().look_at([0, -420, 40], [0, 0, 0], [0, 0, 1]),
               "film": {"type": "hdrfilm", "width": res // 2, "height": res // 2, "rfilter": {"type": "box"}},
               "sampler": {"type": "independent", "sample_count": 1}}
        out.append(QuadratureScene("mri-head", v.array.astype(np.float32), v.bbox_min, v.bbox_max, cam,
                                   sigma=0.5, top=255.0))
    if mode == FULL and os.path.exists(CT):
        from dvr_mi.volumes.files import load_volume
        v = load_volume(CT)
        cam = {"type": "perspective", "fov": 30,
               "to_world": mi.ScalarTransform4f().look_at([250, 560, 250], [0, 0, 0], [0, 0, 1]),
               "film": {"type": "hdrfilm", "width": res // 2, "height": res // 2, "rfilter": {"type": "box"}},
               "sampler": {"type": "independent", "sample_count": 1}}
        out.append(QuadratureScene("ct-head", v.array.astype(np.float32), v.bbox_min, v.bbox_max, cam,
                                   sigma=0.5, top=float(v.array.max()), bottom=float(v.array.min())))
    return out


def _table_cost(scene, dx):
    """[entries per axis, MiB, build s, rebuild s] of the scene's tfmedium table at step dx: the
    rebuild after ``set_transfer_function`` (the same control points, new values), which is what
    an interactive transfer-function edit costs."""
    import time
    from dvr_mi.rules.preintegrated.rule import segments_of
    medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
    seg = segments_of(medium, dx)
    tf = medium.tf
    start = time.perf_counter()
    medium.set_transfer_function(type(tf)(tf.color_x, tf.color_rgb[::-1].copy(), tf.sigma_x, tf.sigma * 0.9))
    rebuilt = segments_of(medium, dx)
    rebuild = time.perf_counter() - start
    return [rebuilt.table.size, seg.table.nbytes / 2 ** 20, seg.table.build_seconds, rebuild]


def ray_errors(img, ref):
    """Per-ray error |L - L_ref| / max(L_ref, 1e-3), largest channel."""
    return np.max(np.abs(img - ref) / np.maximum(np.abs(ref), 1e-3), axis=1)


def time_to(points, target):
    """(time, reached) to reach ``target`` max error on a rule's front [(time, error)]:
    log-log interpolation between the measured points, the least time of any point that meets
    it, or (the slowest time, False) where none does."""
    pts = sorted(points, key=lambda p: p[0])
    best = None
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if e0 > target >= e1:
            f = (np.log(target) - np.log(e0)) / (np.log(e1) - np.log(e0))
            cand = float(np.exp(np.log(t0) + f * (np.log(t1) - np.log(t0))))
            best = cand if best is None else min(best, cand)
    meets = [t for t, e in pts if e <= target]
    if meets:
        best = min(best, min(meets)) if best is not None else min(meets)
    return (best, True) if best is not None else (pts[-1][0], False)


def run(mode, progress=None, out_dir=None):
    res = StudyResult("quadrature", "Quadrature: accuracy per unit time of riemann, preintegrated, adaptive, split")
    factors = [2, 1, 0.5, 0.25, 0.125, 0.0625] if mode == FULL else [1, 0.5, 0.25, 0.125]
    repeats = 3 if mode == FULL else 1
    rows, times_rows, fronts, table_rows = [], [], {}, []
    for sc in scenes(mode):
        rays = as_traced(*pixel_centre_rays(mi.load_dict(sc.camera)))
        k = 4 if mode == FULL else 1          # timing rays per axis: 4x the error rays (full), the same (quick)
        dense = dict(sc.camera, film=dict(sc.camera["film"], width=k * sc.camera["film"]["width"],
                                          height=k * sc.camera["film"]["height"]))
        timing = pixel_centre_rays(mi.load_dict(dense))
        for shape in (*TF_SHAPES, ABSORPTION):
            text = transfer_function(shape, sc.top, sc.sigma, sc.bottom)
            scene = sc.scene(text)
            box = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None).bbox()
            field = GridField(sc.grid, list(box.min), list(box.max))
            ref, _, ref_err = reference_radiance(field, TFOptics(parse_inline(text)), *rays, BACKGROUND, rtol=1e-9,
                                                 kmax=32)
            key = f"{sc.name}/{shape}"
            curves = {"riemann": [], "preintegrated": [], "split": []}
            curves.update({"adaptive": []} if shape != ABSORPTION else {"volpath": []})

            def measure(rule, param, spp=1, **kw):
                integ = mi.load_dict({"type": "volpath"} if rule == "volpath" else
                                     {"type": "dvr", "jitter": False, "termination": 1.0, "quadrature": rule, **kw})
                t, _, _ = timed(lambda: trace_rays(scene, *timing, spp, 0, integ), repeats)
                img = render_rays(scene, *rays, spp, 1, integ)[:, :3]
                e = ray_errors(img, ref)
                curves[rule].append({"param": param, "seconds": t, "max_error": float(e.max()),
                                     "rmse": relative_rmse(img, ref), "ray_errors": e})
            for f in factors:
                for rule in ("riemann", "preintegrated"):
                    measure(rule, f, step_size=f * sc.voxel)
            for tol in (TOLERANCES if shape != ABSORPTION else ()):
                measure("adaptive", tol, step_size=0.25 * sc.voxel, tolerance=tol)
            for tol in SPLIT_TOLERANCES.get(mode, SPLIT_TOLERANCES["quick"]):
                measure("split", tol, tolerance=tol)
            for spp in (VOLPATH_SPP.get(mode, VOLPATH_SPP["quick"]) if shape == ABSORPTION else ()):
                measure("volpath", spp, spp=spp)
            if shape != ABSORPTION:
                table_rows.append([key] + _table_cost(scene, 0.125 * sc.voxel))
            if progress:
                progress(key)
            fronts[key] = curves
            _summarise(res, key, curves, factors, ref_err, rows, times_rows)
    res.tables["errors"] = (["scene / TF", "rule", "step (voxels), tolerance or spp", "max ray error", "rel. RMSE",
                             "time (s)"], rows)
    res.tables["pre-integration tables"] = (["scene / TF", "entries per axis", "MiB", "build (s)",
                                             "rebuild after set_transfer_function (s)"], table_rows)
    res.tables["time to reach"] = (["scene / TF", "rule"] + [f"time to {t:g} (s)" for t in TARGETS], times_rows)
    res.data["fronts"] = {k: {r: [{kk: vv for kk, vv in p.items() if kk != "ray_errors"} for p in c]
                              for r, c in v.items()} for k, v in fronts.items()}
    if out_dir:
        for name in {k.split("/")[0] for k in fronts}:
            res.figures.append(_plot({k: v for k, v in fronts.items() if k.startswith(name + "/")}, name, out_dir))
    return res


def _target(res, name, value, bound, met=None):
    """One of the targets the study reports in its "targets" table (met or not; not a verdict)."""
    met = value <= bound if met is None else met
    res.tables.setdefault("targets", (["target", "measured", "bound", "met"], []))[1].append(
        [name, float(value), float(bound), "yes" if met else "NO"])


def _summarise(res, key, curves, factors, ref_err, rows, times_rows):
    """Tables, fitted orders and the targets for one scene and transfer function; the
    study's checks are the reference's convergence and that no image holds a NaN."""
    shape = key.split("/")[1]
    res.check(f"{key}: reference integrator converged (error estimate)", ref_err, 1e-8)
    res.check(f"{key}: every rule's images finite", 0.0, 0.0,
              all(np.isfinite(p["max_error"]) for c in curves.values() for p in c))
    res.data.setdefault("reference_error", {})[key] = ref_err
    for rule, c in curves.items():
        for p in c:
            rows.append([key, rule, f"{p['param']:g}", p["max_error"], p["rmse"], p["seconds"]])
        pts = [(p["seconds"], p["max_error"]) for p in c]
        times = [time_to(pts, t) for t in TARGETS]
        times_rows.append([key, rule] + [f"{t:.3g}" if ok else f"> {t:.3g}" for t, ok in times])
        res.data.setdefault("time_to", {}).setdefault(key, {})[rule] = [t if ok else None for t, ok in times]
    for rule in ("riemann", "preintegrated"):
        c = curves[rule]
        order = fit_order([p["param"] for p in c], [p["rmse"] for p in c])
        res.data.setdefault("orders", {}).setdefault(key, {})[rule] = order
    err = {rule: {p["param"]: p["max_error"] for p in curves[rule]} for rule in ("riemann", "preintegrated")}
    h = min(factors)
    r, p = err["riemann"], err["preintegrated"]
    held = [q["max_error"] / q["param"] for q in curves["split"] if q["param"] in GUARANTEED]
    res.check(f"{key}: split, every ray within the tolerance (worst ray error / tolerance, 1e-2..1e-5)",
              max(held), 1.0)
    least = min(q["max_error"] / q["param"] for q in curves["split"])
    _target(res, f"{key}: split, worst ray error / tolerance at its loosest (>= 1e-2: not wasteful)", least,
            1e-2, least >= 1e-2)
    if shape == ABSORPTION:
        return
    if shape == "sharp":
        _target(res, f"{key}: preintegrated at 4h / riemann at h (h = {h:g} voxel)", p[4 * h] / r[h], 1.0)
        _target(res, f"{key}: riemann / preintegrated at equal step h (>= 5)", r[h] / p[h], 5.0, r[h] / p[h] >= 5.0)
    elif shape == "moderate":
        _target(res, f"{key}: preintegrated at 2h / riemann at h", p[2 * h] / r[h], 1.5)
    else:
        _target(res, f"{key}: preintegrated / riemann at equal step h", p[h] / r[h], 3.0)
    worst = max(q["max_error"] / q["param"] for q in curves["adaptive"])
    _target(res, f"{key}: adaptive, worst ray error / tolerance (tolerances 1e-2..1e-4)", worst, 2.0)


def _plot(fronts, name, out_dir):
    fig, axes = subplots(len(fronts))
    axes = np.atleast_1d(axes)
    for ax, (key, curves) in zip(axes, sorted(fronts.items())):
        for rule, marker in (("riemann", "o-"), ("preintegrated", "s-"), ("adaptive", "^-"), ("split", "d-"),
                             ("volpath", "x-")):
            if rule not in curves:
                continue
            c = curves[rule]
            ax.loglog([p["seconds"] for p in c], [p["max_error"] for p in c], marker, label=rule)
        for t in TARGETS:
            ax.axhline(t, color="grey", lw=0.5, ls=":")
        finish_axes(ax, "time (s)", "max ray error", key.split("/")[1])
    return save_figure(fig, out_dir, f"quadrature_{name}.png", f"time against error: {name}")


def count(mode):
    return (len(TF_SHAPES) + 1) * (1 + os.path.exists(MRI) + (mode == FULL and os.path.exists(CT)))
