"""What the throughput and lookup benchmarks share: the benchmark scene (Marschner-Lobb in the
cube [-1, 1]^3, the demo transfer function, an oblique camera), its pixel-centre rays with their
entry distances and step counts, and the grid as a plain ``mi.Texture3f`` for the probe kernels."""
from __future__ import annotations

import os

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from ..scenes import SCENES_DIR

DEMO_TF = os.path.join(SCENES_DIR, "tf", "marschner_lobb.json")


def scene_dict(filename, tf, res, integrator, camera=((3.2, 2.4, 3.2), (0, 0, 1)), scale=1.0):
    origin, up = camera
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": {
            "type": "perspective", "fov": 35,
            "to_world": mi.ScalarTransform4f().look_at(list(origin), [0, 0, 0], list(up)),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "env": {"type": "constant", "radiance": 0.1},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "to_world": mi.ScalarTransform4f().scale(scale),
                 "interior": {"type": "tfmedium", "filename": filename, "transfer_function": tf}},
    }


def probe_rays(size, res, step):
    """The benchmark camera's pixel-centre rays through the Marschner-Lobb cube [-1, 1]^3:
    (origins, directions, entry distances, step counts, opaque step) as Dr.Jit arrays, and the
    total number of samples."""
    from dvr_mi.validation.references import box_interval, pixel_rays
    sensor = mi.load_dict(scene_dict(f"marschner-lobb:{size}", DEMO_TF, res, {"type": "dvr"})["sensor"])
    o, d = pixel_rays(sensor, 1)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    t0, t1 = box_interval(o, d, (-1, -1, -1), (1, 1, 1))
    n = np.where(t1 > t0, np.ceil((t1 - t0) / step), 0).astype(np.uint32)
    O = mi.Point3f(*[mi.Float(o[:, i].astype(np.float32)) for i in range(3)])
    D = mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)])
    T0, N = mi.Float(t0.astype(np.float32)), mi.UInt32(n)
    dr.eval(O, D, T0, N)
    return (O, D, T0, N, dr.opaque(mi.Float, step)), float(n.astype(np.float64).sum())


def volume_texture(size):
    """The Marschner-Lobb grid as a trilinear ``mi.Texture3f`` over the unit cube."""
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    return mi.Texture3f(mi.TensorXf(marschner_lobb_grid(size)[..., None]), use_accel=False,
                        filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
