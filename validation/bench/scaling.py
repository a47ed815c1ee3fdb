"""Scaling and memory of the dvr integrator: time against image size, volume size and step
count, and peak resident memory, each configuration in a fresh process (so the peak is its own).

A benchmark, not a test: prints tables and writes JSON with --json.

    python -m dvr_mi.validation.bench.scaling [--json out.json] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys


import numpy as np

from ..records import write_json
from ..timing import fresh_process_json, timed_once
from ..scenes import SCENES_DIR

DEMO_TF = os.path.join(SCENES_DIR, "tf", "marschner_lobb.json")

MODULE = "dvr_mi.validation.bench.scaling"


def child(argv):
    """One configuration, in this (fresh) process: its median render time, samples and peak memory."""
    import dvr_mi  # noqa: F401  (LLVM check, plugins)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    size, res, step_factor, shading = int(argv[0]), int(argv[1]), float(argv[2]), argv[3]
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "jitter": False, "termination": 1.0, "empty_space_skipping": False,
                       "shading": shading, "step_size": step_factor * 2.0 / size, "steps_aov": True},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": mi.ScalarTransform4f().look_at([3.2, 2.4, 3.2], [0, 0, 0], [0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "sun": {"type": "directional", "direction": [-1, -1, -1]},
        "env": {"type": "constant", "radiance": 0.1},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": f"marschner-lobb:{size}", "transfer_function": argv[4]}}})
    timed_once(lambda: mi.render(scene))
    times = []
    for i in range(3):
        t, img = timed_once(lambda: mi.render(scene, seed=i + 1))
        times.append(t)
    samples = float(np.array(img, dtype=np.float64)[..., 3].sum())
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # MiB (Linux: KiB)
    print(json.dumps({"median_s": sorted(times)[1], "samples": samples, "peak_mib": peak}))
    return 0


def run(size, res, step_factor=0.5, shading="emission"):
    return fresh_process_json(MODULE, size, res, step_factor, shading, DEMO_TF)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    results = {}
    sweeps = {
        "image size (128^3 volume, half-voxel step)": [dict(size=128, res=r) for r in ([128, 256, 512] if args.quick else [128, 256, 512, 1024])],
        "volume size (256^2 image, half-voxel step)": [dict(size=s, res=256) for s in ([64, 128, 256] if args.quick else [64, 128, 256, 512])],
        "step count (128^3, 256^2)": [dict(size=128, res=256, step_factor=f) for f in (1.0, 0.5, 0.25, 0.125)],
        "memory: Phong, precomputed gradients": [dict(size=s, res=r, shading="phong") for s, r in
                                                  ([(256, 256)] if args.quick else [(256, 512), (512, 1024)])],
    }
    for name, configs in sweeps.items():
        print(f"\n{name}")
        print(f"{'volume':>7s} {'image':>6s} {'step':>6s} {'shading':>9s} {'samples':>10s} {'median s':>9s} "
              f"{'ns/sample':>10s} {'peak MiB':>9s} {'bound MiB':>10s}")
        rows = []
        for c in configs:
            r = run(**c)
            # the volume and its copies; Phong's precomputed texels are 4 floats a voxel more
            bound = (3 if c.get("shading", "emission") == "emission" else 5) * 4 * c["size"] ** 3 / 2 ** 20 + 1024
            row = dict(c, **r, bound_mib=bound, ns_per_sample=1e9 * r["median_s"] / max(r["samples"], 1))
            rows.append(row)
            print(f"{c['size']:>6d}^3 {c['res']:>6d} {c.get('step_factor', 0.5):>6.3f} {c.get('shading', 'emission'):>9s} "
                  f"{r['samples']:10.3g} {r['median_s']:9.3f} {row['ns_per_sample']:10.2f} {r['peak_mib']:9.0f} {bound:10.0f}")
        results[name] = rows
    if args.json:
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
