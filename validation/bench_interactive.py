"""Interactive frame rates: the CT head with a bone transfer function, as a user turning the camera
or editing the transfer function sees them.

* orbit: the sensor's ``to_world`` moved through ``mi.traverse`` (a turntable around the head),
  one ``mi.render`` per frame, evaluated;
* transfer-function sweep: ``medium.set_transfer_function`` with the bone band's lower edge moved
  each frame (the macrocells are rebuilt for each, as a user's edit needs).

Frames per second from the median frame time (after the first frames compile), the JIT kernels
launched per frame, and their share of the frame. 1 spp, default ``dvr`` settings.

    python validation/bench_interactive.py [--res 512 1024] [--frames 24] [--json out.json]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from dvr_mi.validation.common import write_json

CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
BONE_TF = "-1024 0 0 0 0; {lo} 0.9 0.8 0.6 0; 700 0.95 0.9 0.8 1.5; 3000 1 1 1 2"
CENTRE = [0.0, 0.0, 0.0]


def camera(angle, distance=520.0):
    o = [distance * math.cos(angle), distance * math.sin(angle), 120.0]
    return mi.ScalarTransform4f().look_at(o, CENTRE, [0, 0, 1])


def scene(res):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "dvr"},
        "sensor": {"type": "perspective", "fov": 35, "to_world": camera(0.0),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": 0.05},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale([124, 124, 82]),
                 "interior": {"type": "tfmedium", "filename": CT, "transfer_function": BONE_TF.format(lo=300)}}})


def frames(sc, update, n, warmup=3):
    """(median frame s, kernels per frame, share of the frame in kernels) of n frames, each
    update(i) then a render, after ``warmup`` untimed frames."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    times, kernels, in_kernels = [], [], []
    for i in range(-warmup, n):
        dr.sync_thread()
        dr.kernel_history()                              # clears it
        t = time.perf_counter()
        update(i)
        img = mi.render(sc, seed=max(i, 0))
        dr.eval(img)
        dr.sync_thread()
        dt = time.perf_counter() - t
        hist = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
        if i >= 0:
            times.append(dt)
            kernels.append(len(hist))
            in_kernels.append(sum(k.get("execution_time", 0.0) for k in hist) / 1e3 / dt)
    return float(np.median(times)), float(np.median(kernels)), float(np.median(in_kernels))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    mi.set_variant("llvm_ad_rgb")
    if not os.path.exists(CT):
        raise SystemExit(f"bench_interactive: {CT} absent: apt-get install invesalius-examples")
    out = []
    print("| image | interaction | frame ms | frames/s | kernels/frame | share in kernels |\n|---|---|---|---|---|---|")
    for res in args.res:
        sc = scene(res)
        params = mi.traverse(sc)
        medium = next(s.interior_medium() for s in sc.shapes() if s.interior_medium() is not None)

        def orbit(i):
            params["sensor.to_world"] = camera(2 * math.pi * (i % args.frames) / args.frames)
            params.update()

        def sweep(i):
            medium.set_transfer_function(BONE_TF.format(lo=250 + 5 * (i % args.frames)))

        for name, update in (("camera orbit", orbit), ("transfer-function sweep", sweep)):
            t, k, share = frames(sc, update, args.frames)
            out.append({"res": res, "interaction": name, "frame_s": t, "fps": 1 / t, "kernels": k, "in_kernels": share})
            print(f"| {res}^2 | {name} | {1e3 * t:.1f} | {1 / t:.1f} | {k:.0f} | {share:.2f} |", flush=True)
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
