"""Cost of dvr's gradients: reverse mode against the primal render, and peak memory against the
number of samples per ray, each configuration in a fresh process (so the peak is its own).

* time: Marschner-Lobb --size^3 ``tfmedium`` (the demo transfer function) at --res^2, 1 spp,
  default settings: the primal render (``mi.render``), then reverse-mode passes (``mi.render``
  with parameters grad-enabled, ``dr.backward`` of the image mean: Mitsuba's primal pass and the
  adjoint replay) for the scale alone, the data grid, the transfer function's values, and the
  grid and the values together, medians of 3 after compilation;
* memory: the same scene at 64^2 with steps giving 1e3, 1e4 and 1e5 samples per ray: peak
  resident memory of a primal render and of a reverse-mode pass. A taped gradient would grow
  with the samples; the replay does not.

--quadrature picks the rule (``riemann`` by default; ``preintegrated`` and ``split`` replay the
parts of each step). ``split`` walks cells whatever the step, so its memory rows change the
grid's resolution instead: Marschner-Lobb 64^3, 128^3 and 256^3, the transfer function's values
and the scale differentiated.

    python -m dvr_mi.validation.bench.gradients [--size 256] [--res 512] [--quadrature riemann] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time


from ..records import write_json
from ..timing import fresh_process_json
from ..scenes import SCENES_DIR

DEMO_TF = os.path.join(SCENES_DIR, "tf", "marschner_lobb.json")

MODULE = "dvr_mi.validation.bench.gradients"


def child(argv):
    """One pass (primal or reverse mode of some keys), in this (fresh) process: median time and peak memory."""
    import dvr_mi  # noqa: F401  (LLVM check, plugins)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    size, res, step, mode, repeats = int(argv[0]), int(argv[1]), float(argv[2]), argv[3], int(argv[5])
    integ = {"type": "dvr", "steps_aov": False, "quadrature": argv[6]}
    if step > 0:
        integ.update(step_size=step, termination=1.0, jitter=False)
    scene = mi.load_dict({
        "type": "scene", "integrator": integ,
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": mi.ScalarTransform4f().look_at([3.2, 2.4, 3.2], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": 0.1},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": f"marschner-lobb:{size}", "transfer_function": argv[4]}}})
    params = mi.traverse(scene)
    names = {"data": "cube.interior_medium.data.data", "tf": "cube.interior_medium.transfer_function.values",
             "scale": "cube.interior_medium.scale"}
    keys = [names[k] for k in mode.split(":")[1].split("+")] if ":" in mode else []

    def once(seed):
        if mode == "primal":
            img = mi.render(scene, seed=seed)
            dr.eval(img)
        else:
            for k in keys:
                dr.enable_grad(params[k])
            params.update()
            img = mi.render(scene, params, seed=seed, seed_grad=seed + 7)
            dr.backward(dr.mean(img, axis=None))
            dr.eval(*[dr.grad(params[k]) for k in keys])
            for k in keys:
                dr.disable_grad(params[k])
        dr.sync_thread()

    once(0)
    times = []
    for i in range(repeats):
        t = time.perf_counter(); once(i + 1); times.append(time.perf_counter() - t)
    times.sort()
    print(json.dumps({"median_s": times[len(times) // 2], "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
    return 0


def measure(size, res, step, mode, repeats=3, quadrature="riemann"):
    """One pass measured in a fresh process (:func:`child`)."""
    return fresh_process_json(MODULE, size, res, step, mode, DEMO_TF, repeats, quadrature)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--quadrature", default="riemann", choices=["riemann", "preintegrated", "split"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    q = args.quadrature
    out = {"quadrature": q, "time": {}, "memory": []}
    print(f"Marschner-Lobb {args.size}^3, {args.res}^2, 1 spp, quadrature {q}, default settings (fresh process each):")
    print("| pass | median s | x primal | peak MiB |\n|---|---|---|---|")
    labels = {"primal": "primal render", "reverse:scale": "reverse mode, scale", "reverse:data": "reverse mode, data grid",
              "reverse:tf": "reverse mode, transfer-function values",
              "reverse:data+tf": "reverse mode, data grid + transfer-function values"}
    for mode, label in labels.items():
        r = out["time"][mode] = measure(args.size, args.res, 0.0, mode, quadrature=q)
        ratio = r["median_s"] / out["time"]["primal"]["median_s"]
        print(f"| {label} | {r['median_s']:.3f} | {ratio:.2f} | {r['peak_mib']:.0f} |", flush=True)
    print()
    if q == "split":
        memory_against_cells(out)
    else:
        memory_against_samples(out, q)
    if args.json:
        write_json(args.json, out)
    return 0


def memory_against_samples(out, q):
    """Peak memory at 1e3, 1e4 and 1e5 samples per ray (the step), grid and values differentiated."""
    print("Peak memory against samples per ray (Marschner-Lobb 64^3, 64^2, jitter off, no termination):")
    print("| samples per ray | primal s | primal MiB | reverse s | reverse MiB |\n|---|---|---|---|---|")
    for n in (1e3, 1e4, 1e5):
        step = 3.0 / n                              # rays cross about 3 units of the cube
        row = {"samples_per_ray": n, "primal": measure(64, 64, step, "primal", repeats=1, quadrature=q),
               "reverse": measure(64, 64, step, "reverse:data+tf", repeats=1, quadrature=q)}
        out["memory"].append(row)
        print(f"| {n:.0e} | {row['primal']['median_s']:.2f} | {row['primal']['peak_mib']:.0f} | "
              f"{row['reverse']['median_s']:.2f} | {row['reverse']['peak_mib']:.0f} |", flush=True)
    mem = [row["reverse"]["peak_mib"] for row in out["memory"]]
    print(f"reverse-mode peak at 1e5 / at 1e3 samples per ray: {mem[-1] / mem[0]:.2f}")


def memory_against_cells(out):
    """``split`` walks cells, whatever the step: peak memory against the grid's resolution (cells
    per ray), the transfer function's values and the scale differentiated (a gradient the size
    of the grid would grow with it by itself); what the reverse pass adds to the primal's peak
    is the replay's memory."""
    print("Peak memory against cells per ray (Marschner-Lobb N^3, 64^2, values + scale differentiated):")
    print("| N | primal s | primal MiB | reverse s | reverse MiB | reverse - primal MiB |\n|---|---|---|---|---|---|")
    for n in (64, 128, 256):
        row = {"size": n, "primal": measure(n, 64, 0.0, "primal", repeats=1, quadrature="split"),
               "reverse": measure(n, 64, 0.0, "reverse:tf+scale", repeats=1, quadrature="split")}
        out["memory"].append(row)
        extra = row["reverse"]["peak_mib"] - row["primal"]["peak_mib"]
        print(f"| {n} | {row['primal']['median_s']:.2f} | {row['primal']['peak_mib']:.0f} | "
              f"{row['reverse']['median_s']:.2f} | {row['reverse']['peak_mib']:.0f} | {extra:.0f} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
