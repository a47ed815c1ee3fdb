"""Throughput of the dvr integrator, empty-space skipping, and a roofline probe.

A benchmark, not a test: prints tables (and writes JSON with --json). Every configuration is
rendered once to compile, then timed over --repeats renders (median, with min and max), all in
this one process. Samples are counted with the integrator's ``steps`` AOV (samples evaluated).

* throughput: Marschner-Lobb --size^3 through the demo transfer function (dense) at --res^2,
  1 spp, in M samples/s, next to a *roofline probe*: a minimal Dr.Jit kernel doing only the same
  trilinear fetches at the same sample positions along the same rays;
* skipping: time with and without empty-space skipping on a dense scene (the demo TF), a sparse
  one (Marschner-Lobb with a narrow TF) and the CT head with a bone-only TF; the images must be
  identical (max abs difference printed).

    python validation/bench_throughput.py [--size 256] [--res 512] [--repeats 5] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from validation.common import machine_info, timed

HERE = os.path.dirname(os.path.abspath(__file__))
DEMO_TF = os.path.join(HERE, "..", "scenes", "tf", "marschner_lobb.json")
NARROW_TF = "0 0 0 0 0; 0.47 0 0 0 0; 0.5 1 0.8 0.3 30; 0.53 0 0 0 0; 1 0 0 0 0"
BONE_TF = "-1024 0 0 0 0; 300 0.9 0.8 0.6 0; 700 0.95 0.9 0.8 1.5; 3000 1 1 1 2"
CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"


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


def measure(sd, integrator, repeats):
    """(median s, min, max, samples evaluated, image) of one configuration."""
    scene = mi.load_dict(sd(dict(integrator, steps_aov=True)))
    img = np.array(mi.render(scene, seed=1), dtype=np.float64)
    scene = mi.load_dict(sd(integrator))
    seeds = iter(range(1, repeats + 2))
    med, times, _ = timed(lambda: mi.render(scene, seed=next(seeds)), repeats)
    return med, min(times), max(times), float(img[..., 3].sum()), img[..., :3]


@dr.syntax
def probe_march(tex, o, d, t0, n, dx):
    """The roofline probe: only the trilinear fetches of the march (same points, same count)."""
    acc = mi.Float(0.0)
    k = mi.UInt32(0)
    active = k < n
    while dr.hint(active, label="roofline probe"):
        p = dr.fma(d, dr.fma(mi.Float(k), dx, t0), o)
        acc += tex.eval(mi.Point3f(p * 0.5 + 0.5), active)[0]
        k += 1
        active &= k < n
    return acc


def roofline(size, res, step, repeats):
    """(median s, samples) of the probe on the pixel-centre rays of the benchmark camera."""
    from dvr_mi.marschner_lobb import marschner_lobb_grid
    from dvr_mi.references import box_interval, pixel_rays
    sensor = mi.load_dict(scene_dict(f"marschner-lobb:{size}", DEMO_TF, res, {"type": "dvr"})["sensor"])
    o, d = pixel_rays(sensor, 1)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    t0, t1 = box_interval(o, d, (-1, -1, -1), (1, 1, 1))
    n = np.where(t1 > t0, np.ceil((t1 - t0) / step), 0).astype(np.uint32)
    tex = mi.Texture3f(mi.TensorXf(marschner_lobb_grid(size)[..., None]), use_accel=False,
                       filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
    O = mi.Point3f(*[mi.Float(o[:, i].astype(np.float32)) for i in range(3)])
    D = mi.Vector3f(*[mi.Float(d[:, i].astype(np.float32)) for i in range(3)])
    T0, N, DX = mi.Float(t0.astype(np.float32)), mi.UInt32(n), dr.opaque(mi.Float, step)
    dr.eval(O, D, T0, N)
    med, _, _ = timed(lambda: probe_march(tex, O, D, T0, N, DX), repeats)
    return med, float(n.astype(np.float64).sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    mi.set_variant(args.variant)
    machine = machine_info()
    out = {"machine": machine, "size": args.size, "res": args.res}
    print(f"{machine['cpu']}, {machine['cpus']} CPUs, {machine['variant']}, LLVM {machine['llvm']}, {machine['date']}")

    # -- throughput and roofline --------------------------------------------------------------
    ml = f"marschner-lobb:{args.size}"
    step = 0.5 * 2.0 / args.size

    def dense(integ):
        return scene_dict(ml, DEMO_TF, args.res, integ)
    print(f"\nThroughput: Marschner-Lobb {args.size}^3, demo transfer function, {args.res}^2, 1 spp, "
          f"step {step:.5f} (half a voxel)")
    header = f"{'configuration':52s} {'samples':>10s} {'median s':>9s} {'min':>6s} {'max':>6s} {'Msamples/s':>11s}"
    print(header + "\n" + "-" * len(header))
    rows = []
    configs = [
        ("dvr, no early termination, no skipping", {"type": "dvr", "termination": 1.0, "empty_space_skipping": False}),
        ("dvr, default (termination 0.999, skipping)", {"type": "dvr"}),
        ("dvr, back_to_front", {"type": "dvr", "compositing": "back_to_front"}),
    ]
    for name, integ in configs:
        med, lo, hi, samples, _ = measure(dense, integ, args.repeats)
        rows.append({"configuration": name, "samples": samples, "median_s": med, "min_s": lo, "max_s": hi,
                     "msamples_per_s": samples / med / 1e6})
        print(f"{name:52s} {samples:10.4g} {med:9.3f} {lo:6.3f} {hi:6.3f} {samples / med / 1e6:11.1f}")
    p_med, p_samples = roofline(args.size, args.res, step, args.repeats)
    rows.append({"configuration": "roofline probe (trilinear fetches only)", "samples": p_samples,
                 "median_s": p_med, "msamples_per_s": p_samples / p_med / 1e6})
    print(f"{'roofline probe (trilinear fetches only)':52s} {p_samples:10.4g} {p_med:9.3f} {'':6s} {'':6s} "
          f"{p_samples / p_med / 1e6:11.1f}")
    ratio = rows[0]["msamples_per_s"] / rows[-1]["msamples_per_s"]
    print(f"dvr (no termination, no skipping) / roofline probe: {ratio:.2f}")
    out["throughput"] = rows
    out["fraction_of_roofline"] = ratio

    # -- empty-space skipping -------------------------------------------------------------------
    cases = [("dense: Marschner-Lobb, demo TF", lambda integ: scene_dict(ml, DEMO_TF, args.res, integ)),
             ("sparse: Marschner-Lobb, narrow TF", lambda integ: scene_dict(ml, NARROW_TF, args.res, integ))]
    if os.path.exists(CT):
        cases.append(("sparse: CT head, bone TF", lambda integ: scene_dict(
            CT, BONE_TF, args.res, integ, camera=((250, 560, 250), (0, 0, 1)), scale=130.0)))
    print(f"\nEmpty-space skipping ({args.res}^2, 1 spp, jitter off, termination 0.999)")
    header = f"{'scene':36s} {'off s':>7s} {'on s':>7s} {'speed-up':>9s} {'samples off':>12s} {'on':>10s} {'max |diff|':>11s}"
    print(header + "\n" + "-" * len(header))
    srows = []
    for name, sd in cases:
        off = measure(sd, {"type": "dvr", "jitter": False, "empty_space_skipping": False}, args.repeats)
        on = measure(sd, {"type": "dvr", "jitter": False}, args.repeats)
        diff = float(np.abs(off[4] - on[4]).max())
        srows.append({"scene": name, "off_s": off[0], "on_s": on[0], "speedup": off[0] / on[0],
                      "samples_off": off[3], "samples_on": on[3], "max_abs_diff": diff})
        print(f"{name:36s} {off[0]:7.3f} {on[0]:7.3f} {off[0] / on[0]:9.2f} {off[3]:12.4g} {on[3]:10.4g} {diff:11.2g}")
    out["skipping"] = srows
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
