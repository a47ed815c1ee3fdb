"""The command line as a user runs it: ``dvr-mi render`` in fresh processes, timed from the
command to its exit.

1. **An orbit of a volume file against the orbit of the shipped scene of it**: ``dvr-mi render
   Cranium.inv3 --preset ct-skin --orbit 4`` against ``dvr-mi render scenes/ct_head.xml --orbit 4``
   (96^2, Phong, a local cluster of the core count), the two commands in turn, ``--runs`` times;
   the medians and their ratio.
2. **A frame in parts against one launch**: the CT head at 1024^2, 4 spp (4 M samples), in 8
   parts, in the command line's parts (8, the rest in one launch once it would take under a
   second) and in one launch, in one process, interleaved; the images are equal bit for bit.

A benchmark, not a test: prints a table and writes JSON with --json.

    python -m dvr_mi.validation.bench.cli [--runs 3] [--json out.json]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..records import write_json
from ..timing import machine_info

CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
SCENES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scenes")
ORBIT = ["--orbit", "4", "-D", "res=96", "-D", "shading=phong", "--quiet"]


def command_seconds(args, folder):
    """Wall seconds of ``dvr-mi render ARGS`` in a fresh interpreter, from start to exit."""
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", *args], cwd=folder, capture_output=True,
                       text=True, timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return time.perf_counter() - t


def orbits(runs, folder):
    commands = {"volume file (Cranium.inv3 --preset ct-skin)": [CT, "--preset", "ct-skin", "-o", "file.png"],
                "shipped scene (scenes/ct_head.xml)": [os.path.join(SCENES, "ct_head.xml"), "-o", "scene.png"]}
    times = {name: [] for name in commands}
    for _ in range(runs):
        for name, args in commands.items():
            times[name].append(command_seconds(args + ORBIT, folder))
    return {name: {"median_s": statistics.median(t), "runs_s": t} for name, t in times.items()}


def parts(runs):
    import drjit as dr
    import mitsuba as mi
    out = {}
    plans = {"one launch": 1, "8 parts": 8, "command line": None}
    for shading in ("emission", "phong"):
        scene = mi.load_file(os.path.join(SCENES, "ct_head.xml"), res="1024", spp="4", shading=shading)
        integrator = scene.integrator()
        times = {name: [] for name in plans}
        images = {name: np.array(integrator.render_parts(scene, parts=k)) for name, k in plans.items()}  # compiles
        for _ in range(runs):
            for name, k in plans.items():
                dr.sync_thread()
                t = time.perf_counter()
                images[name] = np.array(integrator.render_parts(scene, parts=k))
                times[name].append(time.perf_counter() - t)
        out[shading] = {name: statistics.median(t) for name, t in times.items()}
        out[shading]["equal"] = all(np.array_equal(images["one launch"], img) for img in images.values())
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import dvr_mi  # noqa: F401
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    machine = machine_info()
    print(f"# {machine['cpu']}, {machine['cpus']} cores, {machine['date']}")
    with tempfile.TemporaryDirectory() as folder:
        o = orbits(args.runs, folder)
    file_row, scene_row = o.values()
    print("\norbit of 4 frames, 96^2, Phong (a command, start to exit)")
    print(f"{'what':48s} {'median s':>9s}  runs")
    for name, row in o.items():
        print(f"{name:48s} {row['median_s']:9.2f}  {', '.join(f'{t:.2f}' for t in row['runs_s'])}")
    ratio = file_row["median_s"] / scene_row["median_s"]
    print(f"{'ratio volume file / shipped scene':48s} {ratio:9.2f}")
    p = parts(args.runs)
    print("\nCT head 1024^2, 4 spp: the frame in parts (the progress line's) against one launch, s (ratio)")
    print(f"{'shading':10s} {'one launch':>11s} {'8 parts':>14s} {'command line':>14s} equal")
    for shading, row in p.items():
        one = row["one launch"]
        print(f"{shading:10s} {one:11.3f} {row['8 parts']:7.3f} ({row['8 parts'] / one:4.2f}) "
              f"{row['command line']:7.3f} ({row['command line'] / one:4.2f}) {row['equal']}")
    if args.json:
        write_json(args.json, {"machine": machine, "orbit": o, "orbit_ratio": ratio, "parts": p})


if __name__ == "__main__":
    main()
