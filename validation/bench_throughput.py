"""Throughput of the dvr integrator: M samples/s on the Marschner-Lobb 256^3 volume at 512^2.

A benchmark, not a test: prints a table (and writes JSON with --json). Each configuration is
rendered once to compile, then timed over --repeats renders (median, with min and max), in this
one process. Samples are counted exactly with the integrator's ``steps`` AOV.

    python validation/bench_throughput.py [--size 256] [--res 512] [--repeats 5] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import mitsuba as mi

from validation.common import machine_info, timed

DEMO_TF = os.path.join(os.path.dirname(__file__), "..", "scenes", "tf", "marschner_lobb.json")


def scene_dict(size, res, integrator):
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": {
            "type": "perspective", "fov": 35,
            "to_world": mi.ScalarTransform4f().look_at([3.2, 2.4, 3.2], [0, 0, 0], [0, 0, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "env": {"type": "constant", "radiance": 0.1},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": f"marschner-lobb:{size}",
                              "transfer_function": DEMO_TF}},
    }


def count_samples(size, res, integrator):
    scene = mi.load_dict(scene_dict(size, res, dict(integrator, steps_aov=True)))
    img = mi.render(scene, seed=1)
    return float(np.array(img, dtype=np.float64)[..., 3].sum())


CONFIGS = [
    ("front_to_back, termination 0.999 (default)", {"type": "dvr"}),
    ("front_to_back, no early termination", {"type": "dvr", "termination": 1.0}),
    ("back_to_front", {"type": "dvr", "compositing": "back_to_front"}),
    ("front_to_back, jitter off", {"type": "dvr", "jitter": False}),
]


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
    print(f"dvr throughput: Marschner-Lobb {args.size}^3, {args.res}x{args.res}, 1 spp, "
          f"{machine['variant']}, {machine['cpus']} CPUs, LLVM {machine['llvm']}")
    rows = []
    header = f"{'configuration':46s} {'samples':>12s} {'median s':>9s} {'min s':>7s} {'max s':>7s} {'M samples/s':>12s}"
    print(header)
    print("-" * len(header))
    for name, integ in CONFIGS:
        samples = count_samples(args.size, args.res, integ)
        scene = mi.load_dict(scene_dict(args.size, args.res, integ))
        seeds = iter(range(1, args.repeats + 2))
        med, times, _ = timed(lambda: mi.render(scene, seed=next(seeds)), args.repeats)
        row = {"configuration": name, "integrator": integ, "samples": samples, "median_s": med,
               "min_s": min(times), "max_s": max(times), "msamples_per_s": samples / med / 1e6}
        rows.append(row)
        print(f"{name:46s} {samples:12.4g} {med:9.3f} {min(times):7.3f} {max(times):7.3f} "
              f"{row['msamples_per_s']:12.1f}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "size": args.size, "res": args.res, "rows": rows}, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
