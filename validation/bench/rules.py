"""A frame's cost per quadrature rule on the shipped CT head scene (`scenes/ct_head.xml`, its bone
and skin transfer function): with shading ``emission``, ``riemann`` at its default step,
``preintegrated``, ``adaptive`` and ``split`` at tolerances 1e-2 and 1e-4; with shading ``phong``,
``riemann`` and ``split`` at 1e-2 (the lighting at its quadrature nodes); each at --res^2 and
1 spp, its ratio to ``riemann`` with the same shading.

A benchmark, not a test: prints a table (and writes JSON with --json). The rules are timed in
turn, one frame of each per round after one untimed frame each (compilation), all in this one
process, so their ratios to ``riemann`` come from the same run; medians over --repeats rounds.

    python -m dvr_mi.validation.bench.rules [--res 512] [--repeats 3] [--json out.json]
"""
from __future__ import annotations

import argparse
import os

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import mitsuba as mi

from ..records import write_json
from ..scenes import SCENES_DIR
from ..timing import machine_info
from .throughput import time_in_turn

SCENE = os.path.join(SCENES_DIR, "ct_head.xml")

#: (label, the dvr integrator's parameters)
RULES = (("riemann", {"quadrature": "riemann"}),
         ("preintegrated", {"quadrature": "preintegrated"}),
         ("adaptive 1e-2", {"quadrature": "adaptive", "tolerance": 1e-2}),
         ("split 1e-2", {"quadrature": "split", "tolerance": 1e-2}),
         ("split 1e-4", {"quadrature": "split", "tolerance": 1e-4}),
         ("riemann, phong", {"quadrature": "riemann", "shading": "phong"}),
         ("split 1e-2, phong", {"quadrature": "split", "tolerance": 1e-2, "shading": "phong"}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if not mi.variant():
        mi.set_variant("llvm_ad_rgb")
    scene = mi.load_file(SCENE, res=args.res, spp=1)
    integrators = [mi.load_dict({"type": "dvr", **params}) for _, params in RULES]
    timings = time_in_turn([lambda r, it=it: mi.render(scene, integrator=it, spp=1, seed=r + 2)
                            for it in integrators], args.repeats)
    medians = [float(np.median(wall)) for wall, _ in timings]
    base = {params.get("shading", "emission"): s for (_, params), s in zip(RULES, medians) if params["quadrature"] == "riemann"}
    info = machine_info()
    print(f"CT head frame, {args.res}^2, 1 spp, median of {args.repeats} ({info['cpu']}, {info['date']})")
    print(f"{'rule':<20}{'s':>9}{'x riemann':>11}")
    rows = []
    for (label, params), (wall, _), s in zip(RULES, timings, medians):
        ratio = s / base[params.get("shading", "emission")]
        rows.append({"rule": label, "params": params, "seconds": s, "times": wall, "ratio": ratio})
        print(f"{label:<20}{s:9.3f}{ratio:11.2f}")
    if args.json:
        write_json(args.json, {"machine": info, "res": args.res, "repeats": args.repeats, "rows": rows})


if __name__ == "__main__":
    main()
