"""Inverse problems solved with dvr's gradients (``mi.ad.Adam``), for the validator's inverse
study and the example script ``examples/inverse.py``:

* density: recover an absorption-only volume (Marschner-Lobb on an N^3 grid, ``heterogeneous``
  with albedo 0 under a constant environment: the images are transmittances) from V views of
  the known one, starting from a constant grid; the volume RMSE and PSNR against iterations and
  time;
* transfer function: recover the CT head's transfer function (colour and extinction at its
  control points, the x positions fixed) from V renderings, starting from a flat one (grey,
  constant extinction); the image loss and the transfer function's error against iterations.

Each iteration renders every view once (jitter on, a new seed per iteration), backpropagates the
mean squared error against the target images and takes one Adam step; the parameters are then
clamped to their valid range (extinction >= 0, colours in [0, 1]).

"""
from __future__ import annotations

import time

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid

CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
#: The CT head's transfer function to recover (Hounsfield units; soft tissue, then bone).
CT_TF = "-1024 0 0 0 0; -200 0 0 0 0; 40 0.8 0.45 0.35 0.2; 300 0.95 0.9 0.8 0.05; 700 1 1 0.95 1.2; 3000 1 1 1 2"


def views(n, distance, target=(0.0, 0.0, 0.0)):
    """n camera positions spread over a sphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r, phi = np.sqrt(1 - z * z), np.pi * (1 + 5 ** 0.5) * i
    return [np.asarray(target) + distance * np.array([r[k] * np.cos(phi[k]), r[k] * np.sin(phi[k]), z[k]])
            for k in range(n)]


def sensors(positions, res, spp, fov, target=(0.0, 0.0, 0.0)):
    out = {}
    for k, o in enumerate(positions):
        up = [0, 0, 1] if abs(o[2] - target[2]) < 0.99 * np.linalg.norm(np.subtract(o, target)) else [0, 1, 0]
        out[f"view{k}"] = {"type": "perspective", "fov": fov,
                           "to_world": mi.ScalarTransform4f().look_at(list(o), list(target), up),
                           "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                                    "pixel_format": "rgb"},
                           "sampler": {"type": "independent", "sample_count": spp}}
    return out


def optimise(scene, key, targets, iterations, lr, clamp, error, progress=None):
    """Adam on params[key] against the target images (one per sensor); returns the history
    (iteration, seconds, image loss, parameter error) and the final parameter."""
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=lr)
    opt[key] = params[key]
    params.update(opt)
    history, t0 = [], time.perf_counter()
    for it in range(iterations + 1):
        loss = 0.0
        if it == iterations:                        # the final state, measured, no step
            history.append((it, time.perf_counter() - t0, history[-1][2] if history else float("nan"),
                            error(np.array(params[key]))))
            break
        for k, target in enumerate(targets):
            img = mi.render(scene, params, sensor=k, seed=it * len(targets) + k,
                            seed_grad=10_000_000 + it * len(targets) + k)
            l2 = dr.mean(dr.square(img - target), axis=None)
            dr.backward(l2)
            loss += float(np.array(l2).ravel()[0]) / len(targets)
        opt.step()
        opt[key] = clamp(opt[key])
        params.update(opt)
        history.append((it, time.perf_counter() - t0, loss, error(np.array(params[key]))))
        if progress:
            progress(it, history[-1])
    return history, np.array(params[key])


def psnr(x, ref):
    rmse = np.sqrt(np.mean((x - ref) ** 2))
    return float(20 * np.log10(np.max(ref) / max(rmse, 1e-30)))


def density(quick=False, progress=None):
    """The density reconstruction; returns its record (history, final numbers)."""
    n, V, res, iterations = (16, 8, 32, 40) if quick else (64, 32, 48, 120)
    ref = marschner_lobb_grid(n).astype(np.float32) * 2.0
    grid = {"type": "gridvolume", "data": mi.TensorXf(ref[..., None]),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}
    scene_dict = {"type": "scene", "integrator": {"type": "dvr", "step_size": 2.0 / n / 2},
                  "env": {"type": "constant", "radiance": 1.0},
                  "cube": {"type": "cube", "bsdf": {"type": "null"},
                           "interior": {"type": "heterogeneous", "albedo": 0.0, "sigma_t": grid}},
                  **sensors(views(V, 4.0), res, 4, 40)}
    scene = mi.load_dict(scene_dict)
    targets = [mi.TensorXf(np.array(mi.render(scene, sensor=k, spp=64, seed=999 + k))) for k in range(V)]
    key = "cube.interior_medium.sigma_t.data"
    params = mi.traverse(scene)
    params[key] = mi.TensorXf(np.full(ref.shape + (1,), float(ref.mean()), np.float32))
    params.update()
    history, final = optimise(scene, key, targets, iterations, lr=0.05,
                              clamp=lambda x: dr.maximum(x, 0.0),
                              error=lambda x: float(np.sqrt(np.mean((x[..., 0] - ref) ** 2))), progress=progress)
    start_rmse = float(np.sqrt(np.mean((ref.mean() - ref) ** 2)))
    return {"problem": "density", "grid": n, "views": V, "image": res, "iterations": iterations,
            "history": history, "start_rmse": start_rmse, "final_rmse": history[-1][3],
            "final_psnr": psnr(final[..., 0], ref), "start_psnr": psnr(np.full_like(ref, ref.mean()), ref),
            "seconds": history[-1][1]}


def transfer_function(quick=False, progress=None):
    """The CT head's transfer-function reconstruction; returns its record."""
    from dvr_mi.classification.transfer_function import control_points, parse_inline
    V, res, iterations = (4, 48, 30) if quick else (8, 96, 150)
    x, truth = control_points(parse_inline(CT_TF))
    integ = {"type": "dvr", "step_size": 1.0}
    medium = {"type": "tfmedium", "filename": CT, "transfer_function": CT_TF}
    scene = mi.load_dict({"type": "scene", "integrator": integ, "env": {"type": "constant", "radiance": 0.05},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "to_world": mi.ScalarTransform4f().scale([124, 124, 82]), "interior": medium},
                          **sensors(views(V, 520.0), res, 4, 40)})
    targets = [mi.TensorXf(np.array(mi.render(scene, sensor=k, spp=64, seed=999 + k))) for k in range(V)]
    key = "cube.interior_medium.transfer_function.values"
    params = mi.traverse(scene)
    flat = np.tile([0.5, 0.5, 0.5, 0.3], (len(x), 1)).astype(np.float32)
    params[key] = mi.TensorXf(flat)
    params.update()
    sigma_max = float(truth[:, 3].max())

    def clamp(v):
        v = dr.maximum(v, 0.0)
        mask = mi.TensorXf(np.tile([1.0, 1.0, 1.0, 0.0], (len(x), 1)).astype(np.float32))
        return dr.select(mask > 0, dr.minimum(v, 1.0), v)

    def error(v):
        """Mean absolute error over the control points the data reach (x >= -200 HU: the air
        below is never seen), the extinction in units of its largest value."""
        seen = x >= -200
        return float(np.mean(np.abs(v[seen] - truth[seen]) / np.array([1.0, 1.0, 1.0, sigma_max])))

    history, final = optimise(scene, key, targets, iterations, lr=0.02, clamp=clamp, error=error, progress=progress)
    return {"problem": "transfer function", "views": V, "image": res, "iterations": iterations,
            "history": history, "start_error": error(flat), "final_error": history[-1][3],
            "start_loss": history[0][2], "final_loss": history[-2][2] if len(history) > 1 else float("nan"),
            "truth": truth.tolist(), "recovered": final.tolist(), "x": x.tolist(), "seconds": history[-1][1]}


def figure(record, out_dir, name):
    from .plots import finish_axes, save_figure, subplots
    h = np.array(record["history"], np.float64)
    fig, axes = subplots(2)
    axes[0].semilogy(h[:-1, 0], h[:-1, 2], label="image loss (MSE)")
    finish_axes(axes[0], "iteration", "loss", record["problem"])
    if record["problem"] == "density":
        ref_max = 2.0
        axes[1].plot(h[:, 1], 20 * np.log10(ref_max / h[:, 3]), label="volume PSNR (dB)")
        finish_axes(axes[1], "seconds", "PSNR (dB)")
    else:
        axes[1].semilogy(h[:, 0], h[:, 3], label="transfer-function error")
        finish_axes(axes[1], "iteration", "error")
    return save_figure(fig, out_dir, name, f"{record['problem']} reconstruction with dvr's gradients")
