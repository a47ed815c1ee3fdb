"""The validator's scenes: sensors, grid volumes and rays, the absorption-only scenes (dvr and
volpath both estimate the transmittance of a constant environment) and the single-scattering
scenes (one light, albedo 0.8 or a coloured transfer function), each built as a Mitsuba scene
that differs between dvr and volpath only in its integrator.

Absorption: Marschner-Lobb on a grid, as a ``heterogeneous`` medium with albedo 0 and as a
``tfmedium`` with a black transfer function, lit by a constant environment. With no emission and
no scattering, dvr and volpath both estimate bg x exp(-tau), and the float64 reference integrator
gives it to 1e-8."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.validation.reference_integrator import DirectOptics, GridField, TFOptics, reference_radiance
from dvr_mi.classification.transfer_function import parse_inline

#: The checkout's scenes/ folder (the benchmarks read its scenes and transfer functions).
SCENES_DIR = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "scenes"))


def unit_cube_to_world():
    """gridvolume to_world filling [-1, 1]^3."""
    return mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)


def sensor(kind, res, spp=1, sampler="independent", fov=35, copies=1):
    """A camera dict of ``kind`` (``orthographic``, ``perspective``, ``perspective_oblique``),
    ``res``^2 pixels; ``copies`` > 1: a ``batch`` sensor of that many copies of it side by side
    on one film (``res`` x ``copies`` wide), so that one render gives ``copies`` independent
    images of the scene (their samples are other lanes of one wavefront: independent streams),
    at the cost of one trace (:func:`dvr_mi.validation.volpath_comparison.renders`)."""
    film = {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
            "pixel_format": "rgb"}
    smp = {"type": sampler, "sample_count": spp}
    if kind == "orthographic":
        cam = {"type": "orthographic", "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0])
               @ mi.ScalarTransform4f().scale([1.5, 1.5, 1])}
    elif kind == "perspective":
        cam = {"type": "perspective", "fov": fov,
               "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0])}
    elif kind == "perspective_oblique":
        cam = {"type": "perspective", "fov": fov,
               "to_world": mi.ScalarTransform4f().look_at([3.2, 2.4, 3.2], [0, 0, 0], [0, 0, 1])}
    else:
        raise ValueError(f"unknown sensor kind '{kind}'")
    if copies == 1:
        return {**cam, "film": film, "sampler": smp}
    return {"type": "batch", "film": {**film, "width": res * copies}, "sampler": smp,
            **{f"copy_{k}": dict(cam) for k in range(copies)}}


def radiancemeter(origin, direction, medium=None):
    """A one-pixel ``radiancemeter`` sensor dict (one sample), optionally inside the medium with
    scene id ``medium``."""
    d = {"type": "radiancemeter", "origin": list(origin), "direction": list(direction),
         "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
         "sampler": {"type": "independent", "sample_count": 1}}
    if medium is not None:
        d["medium"] = {"type": "ref", "id": medium}
    return d


def grid_volume(array):
    """A gridvolume dict over [-1, 1]^3 from a (Z, Y, X) array."""
    return {"type": "gridvolume", "data": mi.TensorXf(np.asarray(array, np.float32)[..., None]),
            "to_world": unit_cube_to_world()}


def pixel_centre_rays(sensor_obj):
    """One ray per pixel centre of a Mitsuba sensor: (o, d) of shape (H * W, 3)."""
    from dvr_mi.validation.references import pixel_rays
    o, d = pixel_rays(sensor_obj, 1)
    return o.reshape(-1, 3), d.reshape(-1, 3)


# -- absorption only ---------------------------------------------------------------------------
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

    def scene(self, integrator, res, spp=1, copies=1):
        """The scene; only ``integrator`` differs between dvr and volpath (``copies``: of the
        camera, :func:`sensor`)."""
        return mi.load_dict({"type": "scene", "integrator": integrator,
                             "sensor": sensor("perspective_oblique", res, spp, copies=copies),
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


# -- single scattering -------------------------------------------------------------------------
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

    def scene(self, integrator, res, spp=1, copies=1):
        return mi.load_dict({"type": "scene", "integrator": integrator,
                             "sensor": sensor("perspective_oblique", res, spp, copies=copies),
                             "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": self.medium()},
                             **LIGHTS[self.light]})

    def dvr(self):
        """Converged far below volpath's noise: a quarter voxel, jitter on."""
        return {"type": "dvr", "shading": "single_scatter", "step_size": 2.0 / self.n / 4, "termination": 1.0}
