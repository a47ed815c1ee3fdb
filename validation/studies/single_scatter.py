"""Study: dvr's single scattering against Mitsuba's volpath with max_depth = 2.

Same scene, only the integrator changed: ``volpath`` with ``max_depth=2`` (a camera path with one
scattering event and next-event estimation) against ``dvr`` with ``shading="single_scatter"``
(shadow rays through the media by the same quadrature, environment lighting sampled per sample).
Scenes: Marschner-Lobb as a ``heterogeneous`` medium (albedo 0.8) and as a ``tfmedium`` (albedo =
transfer-function colour), each under a directional light, a point light and a constant
environment. The statistics are those of the absorption study (:mod:`dvr_mi.validation.volpath_comparison`):
Welch's t per pixel from K independent renders of each, Bonferroni-corrected.
"""
from __future__ import annotations

from ..records import FULL, StudyResult
from ..scenes import LIGHTS, VOLPATH_SPP_FACTOR, ScatterScene
from ..volpath_comparison import run_comparisons

def scenes(mode):
    return [ScatterScene(kind, light) for kind in ("heterogeneous", "tfmedium") for light in LIGHTS]


def run(mode, progress=None, out_dir=None):
    res = StudyResult("single_scatter", "Single scattering against volpath (max_depth = 2, z/t-test)")
    img_res = 32 if mode == FULL else 16
    K, spp = (64, 32) if mode == FULL else (32, 16)
    # volpath's single-scattering renders are heavy-tailed at 16 spp (rare bright paths), which
    # makes Welch's t anti-conservative: measured, 2 of 8 volpath seeds failed the quick test
    # against the same dvr renders. At 4x the samples per render their means are close to
    # normal (0 of 8 failed, std of t 0.97-1.08).
    cases = ((sc.name, sc.scene({"type": "volpath", "max_depth": 2}, img_res, VOLPATH_SPP_FACTOR * spp, copies=K),
              sc.scene(sc.dvr(), img_res, spp, copies=K // 4), None) for sc in scenes(mode))
    run_comparisons(res, "single_scatter", cases, img_res, K, spp, progress)
    res.data["volpath_spp"] = VOLPATH_SPP_FACTOR * spp
    return res


def count(mode):
    return len(scenes(mode))
