"""Interactive frame rates: the CT head with a bone transfer function, as a user turning the camera
or editing the transfer function sees them.

* orbit: the sensor's ``to_world`` moved through ``mi.traverse`` (a turntable around the head),
  one ``mi.render`` per frame, evaluated;
* transfer-function sweep: ``medium.set_transfer_function`` with the bone band's lower edge moved
  each frame (the macrocells are rebuilt for each, as a user's edit needs).

Each interaction twice: traced (``mi.render`` each frame) and frozen
(:class:`dvr_mi.render.frozen.FrozenRenderer`: the frame's kernels recorded with ``dr.freeze`` and
replayed), interleaved frame by frame; the frozen frames' largest difference to the traced ones
(0: bit for bit). Frames per second from the median frame time (after the first frames compile and
record), the JIT kernels launched per frame, and their share of the frame. 1 spp, default ``dvr``
settings.

    python -m dvr_mi.validation.bench.interactive [--res 512 1024] [--frames 24] [--json out.json]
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

from dvr_mi.render.frozen import FrozenRenderer
from ..records import write_json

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


def timed(render):
    """(image, frame s, JIT kernels, share of the frame in kernels) of one render()."""
    dr.sync_thread()
    dr.kernel_history()                              # clears it
    t = time.perf_counter()
    img = render()
    dr.eval(img)
    dr.sync_thread()
    dt = time.perf_counter() - t
    hist = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    return img, dt, len(hist), sum(k.get("execution_time", 0.0) for k in hist) / 1e3 / dt


def frames(sc, frozen, update, n, warmup=3):
    """Per way of rendering ("traced", "frozen"): (median frame s, kernels per frame, share of
    the frame in kernels) of n frames, each timed from update(i) (done for each way: a
    transfer-function edit rebuilds the table and macrocells for both) to the evaluated image,
    after ``warmup`` untimed frames; and the largest |frozen - traced| over the frames."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    ways = {"traced": lambda i: mi.render(sc, seed=i), "frozen": lambda i: frozen.render(seed=i)}
    rows = {w: [] for w in ways}
    diff = 0.0
    for i in range(-warmup, n):
        images = {}
        for w, render in ways.items():
            images[w], *row = timed(lambda: (update(i), render(max(i, 0)))[1])
            if i >= 0:
                rows[w].append(row)
        diff = max(diff, float(np.abs(np.array(images["frozen"]) - np.array(images["traced"])).max()))
    return {w: tuple(float(np.median(c)) for c in zip(*r)) for w, r in rows.items()}, diff


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    mi.set_variant("llvm_ad_rgb")
    if not os.path.exists(CT):
        raise SystemExit(f"bench.interactive: {CT} absent: apt-get install invesalius-examples")
    out = []
    print("| image | interaction | frame ms traced | frames/s traced | frame ms frozen | frames/s frozen "
          "| frozen / traced | kernels/frame | share in kernels (frozen) | max diff |\n|---|---|---|---|---|---|---|---|---|---|")
    for res in args.res:
        sc = scene(res)
        frozen = FrozenRenderer(sc)
        params = mi.traverse(sc)
        medium = next(s.interior_medium() for s in sc.shapes() if s.interior_medium() is not None)

        def orbit(i):
            params["sensor.to_world"] = camera(2 * math.pi * (i % args.frames) / args.frames)
            params.update()

        def sweep(i):
            medium.set_transfer_function(BONE_TF.format(lo=250 + 5 * (i % args.frames)))

        for name, update in (("camera orbit", orbit), ("transfer-function sweep", sweep)):
            ways, diff = frames(sc, frozen, update, args.frames)
            (tt, kt, st), (tf, kf, sf) = ways["traced"], ways["frozen"]
            out.append({"res": res, "interaction": name, "frame_s": tt, "fps": 1 / tt, "kernels": kt, "in_kernels": st,
                        "frozen_frame_s": tf, "frozen_fps": 1 / tf, "frozen_kernels": kf, "frozen_in_kernels": sf,
                        "frozen_max_diff": diff, "recordings": frozen.n_recordings})
            print(f"| {res}^2 | {name} | {1e3 * tt:.1f} | {1 / tt:.1f} | {1e3 * tf:.1f} | {1 / tf:.1f} | {tt / tf:.2f} "
                  f"| {kf:.0f} | {sf:.2f} | {diff:g} |", flush=True)
        print(f"(recordings of the frozen frame at {res}^2: {frozen.n_recordings})", flush=True)
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
