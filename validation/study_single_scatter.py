"""Study: dvr's single scattering against Mitsuba's volpath with max_depth = 2.

Same scene, only the integrator changed: ``volpath`` with ``max_depth=2`` (a camera path with one
scattering event and next-event estimation) against ``dvr`` with ``shading="single_scatter"``
(shadow rays through the media by the same quadrature, environment lighting sampled per sample).
Scenes: Marschner-Lobb as a ``heterogeneous`` medium (albedo 0.8) and as a ``tfmedium`` (albedo =
transfer-function colour), each under a directional light, a point light and a constant
environment. The statistics are those of the absorption study (:mod:`dvr_mi.validation.study_volpath`):
Welch's t per pixel from K independent renders of each, Bonferroni-corrected.
"""
from __future__ import annotations

from dataclasses import dataclass

import mitsuba as mi

from dvr_mi.marschner_lobb import marschner_lobb_grid

from .common import FULL, StudyResult, grid_volume, sensor
from .study_volpath import run_comparisons

COLOURED_TF = "0 0 0 0 0; 0.35 0.9 0.5 0.2 0.5; 0.5 0.3 0.7 0.9 4; 0.65 0.9 0.9 0.9 0.5; 1 0 0 0 0"
#: volpath renders take this many times dvr's samples per pixel (see run()).
VOLPATH_SPP_FACTOR = 4
LIGHTS = {
    "directional": {"sun": {"type": "directional", "direction": [-1, -0.5, -1], "irradiance": 2.0}},
    "point": {"lamp": {"type": "point", "position": [2.5, 1.5, 2.0], "intensity": 8.0}},
    "environment": {"env": {"type": "constant", "radiance": 0.5}},
}


@dataclass
class ScatterScene:
    kind: str      # "heterogeneous" or "tfmedium"
    light: str     # a key of LIGHTS
    n: int = 32

    @property
    def name(self):
        return f"{self.kind}, {self.light} light"

    def medium(self):
        grid = grid_volume(marschner_lobb_grid(self.n))
        if self.kind == "heterogeneous":
            return {"type": "heterogeneous", "albedo": 0.8, "scale": 2.0, "sigma_t": grid}
        return {"type": "tfmedium", "data": grid, "transfer_function": COLOURED_TF}

    def scene(self, integrator, res, spp=1):
        return mi.load_dict({"type": "scene", "integrator": integrator,
                             "sensor": sensor("perspective_oblique", res, spp),
                             "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": self.medium()},
                             **LIGHTS[self.light]})

    def dvr(self):
        """Converged far below volpath's noise: a quarter voxel, jitter on."""
        return {"type": "dvr", "shading": "single_scatter", "step_size": 2.0 / self.n / 4, "termination": 1.0}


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
    cases = ((sc.name, sc.scene({"type": "volpath", "max_depth": 2}, img_res, VOLPATH_SPP_FACTOR * spp),
              sc.scene(sc.dvr(), img_res, spp), None) for sc in scenes(mode))
    run_comparisons(res, "single_scatter", cases, img_res, K, spp, progress)
    res.data["volpath_spp"] = VOLPATH_SPP_FACTOR * spp
    return res


def count(mode):
    return len(scenes(mode))
