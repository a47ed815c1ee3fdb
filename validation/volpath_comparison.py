"""The statistical comparison of dvr with Mitsuba's volpath (or any Monte Carlo integrator) on
one scene: K independent renders of each (one render of K copies of the camera), Welch's t per pixel (luminance), Bonferroni-corrected
like Mitsuba's own ``RenderingRegressionTest``, the mean and spread of t, and the bias with its
95 % interval. Pixels where an absorption-only volpath estimate is too skewed for the normal
approximation (fewer than MIN_EXPECTED expected successes or failures of its binomial samples)
are counted and left out. The absorption, single-scattering and placement studies all use it."""
from __future__ import annotations

import numpy as np
import mitsuba as mi
from scipy import stats


ALPHA = 0.01
#: Accepted spread of the per-pixel t statistics (a t distribution with ~31 degrees of freedom
#: has standard deviation 1.03).
STD_T = (0.8, 1.25)
#: Expected successes and failures a pixel needs to enter the t-test (see the module docstring).
MIN_EXPECTED = 50
#: Least share of the image that must be testable (not constant, not skewed).
MIN_TESTED = 0.2


def luminance(img):
    return img[..., :3] @ np.array([0.212671, 0.715160, 0.072169])


def renders(scene, K, seed0):
    """K independent renders of ``scene`` as luminance (K, H, W): one render of a camera of K
    copies side by side (:func:`dvr_mi.validation.scenes.sensor`: each copy's samples other
    lanes of the wavefront), else K renders with the seeds seed0, seed0 + 1, ..."""
    if scene.sensors()[0].class_name() == "BatchSensor":
        img = luminance(np.array(mi.render(scene, seed=seed0), dtype=np.float64))
        if img.shape[1] % K:
            raise ValueError(f"a batch camera of {img.shape[1]} columns is not {K} copies")
        return np.stack(np.split(img, K, axis=1))
    return np.stack([luminance(np.array(mi.render(scene, seed=seed0 + i), dtype=np.float64))
                     for i in range(K)])


def binomial_ok(dv_mean, background, samples):
    """Pixels whose absorption-only volpath estimate (binomial, p = T) has at least
    MIN_EXPECTED expected successes and failures."""
    T = dv_mean / background
    return (T * samples >= MIN_EXPECTED) & ((1 - T) * samples >= MIN_EXPECTED)


def compare(vp, dv, normal_ok=None):
    """Welch's test per pixel between stacks (K, H, W) of volpath and dvr renders, on the pixels
    where ``normal_ok`` (default: all) says the normal approximation holds."""
    K1, K2 = len(vp), len(dv)
    m1, m2 = vp.mean(0), dv.mean(0)
    v1, v2 = vp.var(0, ddof=1) / K1, dv.var(0, ddof=1) / K2
    se = np.sqrt(v1 + v2)
    if normal_ok is None:
        normal_ok = np.ones(m1.shape, bool)
    # volpath renders all equal (e.g. a rare scattering event never sampled, so all 0) give no
    # variance estimate: such pixels cannot be tested either
    normal_ok = normal_ok & (v1 > 0)
    varies = se > 1e-12 * np.maximum(np.abs(m1), 1e-30)
    live = varies & normal_ok
    t = np.zeros_like(m1)
    t[live] = (m1 - m2)[live] / se[live]
    dof = np.where(live, (v1 + v2) ** 2 / np.maximum(v1 ** 2 / (K1 - 1) + v2 ** 2 / (K2 - 1), 1e-300), 1.0)
    p = 2 * stats.t.sf(np.abs(t), dof)
    N = int(live.sum())
    diff = (m1 - m2)[live]
    bias = float(diff.mean()) if N else float("nan")
    ci = float(1.96 * np.sqrt(np.sum(se[live] ** 2)) / max(N, 1))
    mean_level = float(m2[live].mean()) if N else 1.0
    const = ~varies                       # e.g. rays that miss the medium: both exact
    dead_diff = float(np.max(np.abs(m1 - m2)[const])) if np.any(const) else 0.0
    return {"mean_volpath": float(m1.mean()), "mean_dvr": float(m2.mean()),
            "pixels": N, "skewed_pixels_left_out": int((varies & ~normal_ok).sum()),
            "constant_pixels": int(const.sum()), "min_p": float(p[live].min()) if N else 1.0, "bonferroni": ALPHA / max(N, 1),
            "mean_t": float(t[live].mean()) if N else 0.0, "std_t": float(t[live].std()) if N else 1.0,
            "bias": bias, "bias_ci95": ci, "relative_bias": bias / mean_level,
            "relative_ci95": ci / mean_level, "max_abs_diff_constant_pixels": dead_diff,
            "expected_std_t": float(np.sqrt(np.median(dof[live]) / (np.median(dof[live]) - 2)))
            if N and np.median(dof[live]) > 2 else float("nan")}


def record(res, name, s, img_res, rows):
    """The verdicts of one comparison into ``res`` and a table row into ``rows``."""
    N = max(s["pixels"], 1)
    ok_p = s["min_p"] >= s["bonferroni"]
    ok_mean = abs(s["mean_t"]) <= 4.0 / np.sqrt(N) * max(s["std_t"], 1.0)
    ok_std = STD_T[0] <= s["std_t"] <= STD_T[1]
    ok_const = s["max_abs_diff_constant_pixels"] <= 1e-5
    ok_n = s["pixels"] >= MIN_TESTED * img_res * img_res
    res.check(f"{name}: smallest p-value", s["min_p"], s["bonferroni"], ok_p,
              "passes when min p >= alpha / pixels (the bound)")
    res.check(f"{name}: mean t consistent with 0", abs(s["mean_t"]), 4.0 / np.sqrt(N) * max(s["std_t"], 1.0), ok_mean)
    res.check(f"{name}: spread of t", s["std_t"], STD_T[1], ok_std, f"accepted range {list(STD_T)}")
    res.check(f"{name}: pixels without variance agree", s["max_abs_diff_constant_pixels"], 1e-5, ok_const)
    res.check(f"{name}: enough pixels tested", s["pixels"], MIN_TESTED * img_res * img_res, ok_n,
              f"at least {MIN_TESTED:.0%} of the image")
    ok = ok_p and ok_mean and ok_std and ok_const and ok_n
    rows.append([name, f"{s['pixels']} ({s['skewed_pixels_left_out']})", f"{s['min_p']:.3g} ({s['bonferroni']:.2g})",
                 s["mean_t"], f"{s['std_t']:.3f} ({s['expected_std_t']:.3f})", s["relative_bias"],
                 s["relative_ci95"], ok])
    return ok


TABLE_HEADER = ["scene", "pixels tested (left out)", "min p (Bonferroni bound)", "mean t", "std t (expected)",
                "relative bias", "95% CI", "pass"]


def run_comparisons(res, table, cases, img_res, K, spp, progress=None):
    """For each case (name, volpath scene, dvr scene, validity or None): K volpath renders and
    K/4 dvr renders, the per-pixel t-test on the pixels validity(dvr renders) allows, the
    verdicts into ``res`` and a row of ``res.tables[table]``."""
    rows = []
    for name, vp_scene, dv_scene, validity in cases:
        vp = renders(vp_scene, K, 0)
        dv = renders(dv_scene, K // 4, 10_000)
        s = compare(vp, dv, None if validity is None else validity(dv))
        record(res, name, s, img_res, rows)
        res.data[name] = s
        if progress:
            progress(name)
    res.tables[table] = (TABLE_HEADER, rows)
    res.data.update({"K": K, "spp": spp, "image": img_res})
    return res
