"""The absorption-only validation scenes shared by the volpath-agreement and time-vs-error
studies: Marschner-Lobb on a grid, as a ``heterogeneous`` medium with albedo 0 and as a
``tfmedium`` with a black transfer function, lit by a constant environment. With no emission and
no scattering, dvr and volpath both estimate bg x exp(-tau), and the float64 reference integrator
gives it to 1e-8."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import mitsuba as mi

from dvr_mi.marschner_lobb import marschner_lobb_grid
from dvr_mi.reference_integrator import DirectOptics, GridField, TFOptics, reference_radiance
from dvr_mi.transfer_function import parse_inline

from .common import grid_volume, sensor

BACKGROUND = (1.0, 0.9, 0.8)
BLACK_TF = "0 0 0 0 0; 0.4 0 0 0 0.5; 0.5 0 0 0 3; 0.6 0 0 0 0.5; 1 0 0 0 0"


@dataclass
class AbsorptionScene:
    kind: str          # "heterogeneous" or "tfmedium"
    scale: float
    n: int             # grid resolution

    @property
    def name(self):
        return f"{self.kind}, scale {self.scale:g}"

    @property
    def voxel(self):
        return 2.0 / self.n

    def grid(self):
        return marschner_lobb_grid(self.n)

    def medium(self):
        if self.kind == "heterogeneous":
            return {"type": "heterogeneous", "albedo": 0.0, "scale": self.scale,
                    "sigma_t": grid_volume(self.grid())}
        return {"type": "tfmedium", "data": grid_volume(self.grid()), "transfer_function": BLACK_TF,
                "scale": self.scale}

    def scene(self, integrator, res, spp=1):
        """The scene; only ``integrator`` differs between dvr and volpath."""
        return mi.load_dict({"type": "scene", "integrator": integrator,
                             "sensor": sensor("perspective_oblique", res, spp),
                             "env": {"type": "constant", "radiance": {"type": "rgb", "value": BACKGROUND}},
                             "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": self.medium()}})

    def reference(self, o, d):
        """Float64 reference radiance along rays (o, d)."""
        field = GridField(self.grid(), (-1,) * 3, (1,) * 3)
        optics = DirectOptics(self.scale) if self.kind == "heterogeneous" else TFOptics(parse_inline(BLACK_TF), self.scale)
        L, _, err = reference_radiance(field, optics, o, d, np.array(BACKGROUND))
        return L, err


def converged_dvr(scene_obj):
    """dvr settings that are converged far below volpath's noise: 1/8 voxel, jitter on (its
    bias is second order, ~2e-5 relative at this step on Marschner-Lobb)."""
    return {"type": "dvr", "step_size": scene_obj.voxel / 8, "termination": 1.0}
