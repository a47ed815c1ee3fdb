"""Throughput of the dvr integrator, empty-space skipping, and a roofline probe.

A benchmark, not a test: prints tables (and writes JSON with --json). Every configuration is
rendered once to compile, then timed over --repeats renders (median, with min and max), all in
this one process. Samples are counted with the integrator's ``steps`` AOV (samples evaluated).

* throughput: Marschner-Lobb --size^3 through the demo transfer function (dense) at --res^2,
  1 spp, in M samples/s (per frame, and for the time in JIT kernels), next to a *roofline
  probe*: a minimal Dr.Jit kernel doing only the same trilinear fetches at the same sample
  positions along the same rays, timed in turn with the renders;
* skipping: time with and without empty-space skipping (ESS) and early ray termination (ERT) on
  a dense scene (the demo TF), one with nothing to skip (a faint TF, non-zero everywhere: the
  cost of skipping), a sparse one (Marschner-Lobb with a narrow TF) and the CT head with a
  bone-only TF; the images with and without skipping must be identical (max abs difference);
  each speed-up is the median over the rounds of one round's ratio (the configurations of a
  scene timed in turn);
* macrocell size: time per frame for 4^3, 8^3 and 16^3 voxel cells, and the time to rebuild the
  grid after a transfer-function change.

    python -m dvr_mi.validation.bench.throughput [--size 256] [--res 512] [--repeats 5] [--json out.json]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import time

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from ..records import write_json
from ..timing import machine_info, timed_once
from .probes import DEMO_TF, probe_rays, scene_dict, volume_texture

NARROW_TF = "0 0 0 0 0; 0.47 0 0 0 0; 0.5 1 0.8 0.3 30; 0.53 0 0 0 0; 1 0 0 0 0"
FAINT_TF = "0 0.5 0.5 0.5 0.002; 1 0.5 0.5 0.5 0.002"     # non-zero everywhere: nothing to skip
BONE_TF = "-1024 0 0 0 0; 300 0.9 0.8 0.6 0; 700 0.95 0.9 0.8 1.5; 3000 1 1 1 2"
CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"


def measure_interleaved(configs, repeats):
    """Per (scene dict function, integrator) configuration, (median s, min, max, samples
    evaluated, image, median s in kernels, each round's seconds), the configurations timed in
    turn, one render of each per round: the machine's slow phases hit all of them alike, so
    the ratios of one round's frames (:func:`round_ratio`) are steadier than those of
    back-to-back series."""
    out = [samples_and_image(sd, integrator) for sd, integrator in configs]
    scenes = [mi.load_dict(sd(integrator)) for sd, integrator in configs]
    timings = time_in_turn([lambda r, scene=scene: mi.render(scene, seed=r + 2) for scene in scenes], repeats)
    return [(float(np.median(t)), min(t), max(t), samples, img, float(np.median(k)), list(t))
            for (t, k), (samples, img) in zip(timings, out)]


def round_ratio(a, b):
    """The median over the rounds of a's seconds over b's (two configurations of
    :func:`measure_interleaved`, whose rounds pair frames of the same moment).

    >>> round_ratio((0, 0, 0, 0, 0, 0, [2.0, 4.0, 3.0]), (0, 0, 0, 0, 0, 0, [1.0, 1.0, 2.0]))
    2.0
    """
    return float(np.median(np.array(a[6]) / np.array(b[6])))


def samples_and_image(sd, integrator):
    """(samples evaluated, RGB image) of one render with the ``steps`` AOV."""
    img = np.array(mi.render(mi.load_dict(sd(dict(integrator, steps_aov=True))), seed=1), dtype=np.float64)
    return float(img[..., 3].sum()), img[..., :3]


def time_in_turn(fns, repeats):
    """Wall and JIT-kernel seconds of each fn(round) (returning Dr.Jit values to evaluate), one
    call of each per round, after one untimed call each: [(wall times, kernel times)]."""
    for fn in fns:
        dr.eval(fn(-1))
    out = [([], []) for _ in fns]
    for r in range(repeats):
        for fn, (wall, kern) in zip(fns, out):
            dr.set_flag(dr.JitFlag.KernelHistory, True)
            wall.append(timed_once(lambda: fn(r))[0])
            kern.append(kernel_seconds(dr.kernel_history()))
    return out


def kernel_seconds(history):
    """Seconds spent in the JIT kernels of a kernel history (the rest of a frame is Python
    tracing, the film and memory operations)."""
    return sum(k.get("execution_time", 0.0) for k in history if k["type"] == dr.KernelType.JIT) / 1e3


def grid_build_time(sd, integrator):
    """Seconds to rebuild the macrocell grid after a transfer-function change (the data's cell
    ranges are cached), as the first render after the change does."""
    scene = mi.load_dict(sd(integrator))
    mi.render(scene)
    medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
    integ = scene.integrator()
    medium.set_transfer_function(dataclasses.replace(medium.tf))   # the same TF, a new object: a rebuild
    t0 = time.perf_counter()
    integ.prepare_context(scene, scene.sensors()[0])
    return time.perf_counter() - t0


def per_core(rows, srows, res, cores):
    """Rays and samples a second per core of every configuration and scene (a frame's rays: one
    per pixel; samples: those evaluated, the ``steps`` AOV), the numbers papers quote (Knoll et al.
    2011: about 1.1 M rays/s a core on a 2048^2 x 1920 volume with empty-space skipping); printed,
    and returned as rows."""
    rays = res * res
    out = [{"case": r["configuration"], "rays_per_s_core": rays / r["median_s"] / cores,
            "samples_per_s_core": r["samples"] / r["median_s"] / cores} for r in rows]
    for r in srows:
        out.append({"case": f"{r['scene']}: skipping and termination", "rays_per_s_core": rays / r["both_s"] / cores,
                    "samples_per_s_core": r["samples_on"] / r["both_s"] / cores})
    print(f"\nPer core ({cores} threads; {res}^2 rays a frame, samples evaluated)")
    header = f"{'case':72s} {'M rays/s/core':>14s} {'M samples/s/core':>17s}"
    print(header + "\n" + "-" * len(header))
    for r in out:
        print(f"{r['case']:72s} {r['rays_per_s_core'] / 1e6:14.2f} {r['samples_per_s_core'] / 1e6:17.1f}")
    return out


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
    header = (f"{'configuration':52s} {'samples':>10s} {'median s':>9s} {'min':>6s} {'max':>6s} {'Msamples/s':>11s} "
              f"{'in kernels':>11s}")
    print(header + "\n" + "-" * len(header))
    rows = []
    configs = [
        ("dvr, no early termination, no skipping", {"type": "dvr", "termination": 1.0, "empty_space_skipping": False}),
        ("dvr, no early termination, skipping", {"type": "dvr", "termination": 1.0}),
        ("dvr, default (termination 0.999, skipping)", {"type": "dvr"}),
        ("dvr, back_to_front", {"type": "dvr", "compositing": "back_to_front"}),
    ]
    samples = [samples_and_image(dense, integ)[0] for _, integ in configs]
    scenes = [mi.load_dict(dense(integ)) for _, integ in configs]
    rays, p_samples = probe_rays(args.size, args.res, step)
    tex = volume_texture(args.size)
    fns = [lambda r, scene=scene: mi.render(scene, seed=r + 2) for scene in scenes]
    fns.append(lambda r: probe_march(tex, *rays))
    timings = time_in_turn(fns, args.repeats)            # dvr and the probe in turn: same noise
    names = [name for name, _ in configs] + ["roofline probe (trilinear fetches only)"]
    for name, n, (wall, kern) in zip(names, samples + [p_samples], timings):
        med = float(np.median(wall))
        rows.append({"configuration": name, "samples": n, "median_s": med, "min_s": min(wall), "max_s": max(wall),
                     "kernel_median_s": float(np.median(kern)), "msamples_per_s": n / med / 1e6,
                     "kernel_msamples_per_s": n / float(np.median(kern)) / 1e6})
        print(f"{name:52s} {n:10.4g} {med:9.3f} {min(wall):6.3f} {max(wall):6.3f} {n / med / 1e6:11.1f} "
              f"{rows[-1]['kernel_msamples_per_s']:11.1f}")
    ratio = rows[0]["msamples_per_s"] / rows[-1]["msamples_per_s"]
    kernel_ratio = rows[0]["kernel_msamples_per_s"] / rows[-1]["kernel_msamples_per_s"]
    print(f"dvr (no termination, no skipping) / roofline probe: {ratio:.2f} per frame, {kernel_ratio:.2f} in kernels")
    # with skipping, samples count those evaluated; the table is also skipped where the data
    # value lies outside the transfer function's support
    skip_ratio = rows[1]["msamples_per_s"] / rows[-1]["msamples_per_s"]
    skip_kernel_ratio = rows[1]["kernel_msamples_per_s"] / rows[-1]["kernel_msamples_per_s"]
    print(f"dvr (no termination, skipping) / roofline probe: {skip_ratio:.2f} per frame, "
          f"{skip_kernel_ratio:.2f} in kernels (per sample evaluated)")
    out["fraction_of_roofline_kernels"] = kernel_ratio
    out["fraction_of_roofline_skipping"] = skip_ratio
    out["fraction_of_roofline_skipping_kernels"] = skip_kernel_ratio
    out["throughput"] = rows
    out["fraction_of_roofline"] = ratio

    # -- empty-space skipping and early termination ----------------------------------------------
    cases = [("dense: Marschner-Lobb, demo TF", lambda integ: scene_dict(ml, DEMO_TF, args.res, integ)),
             ("nothing empty: Marschner-Lobb, faint TF", lambda integ: scene_dict(ml, FAINT_TF, args.res, integ)),
             ("sparse: Marschner-Lobb, narrow TF", lambda integ: scene_dict(ml, NARROW_TF, args.res, integ))]
    if os.path.exists(CT):
        cases.append(("sparse: CT head, bone TF", lambda integ: scene_dict(
            CT, BONE_TF, args.res, integ, camera=((250, 560, 250), (0, 0, 1)), scale=130.0)))
    print(f"\nEmpty-space skipping and early termination ({args.res}^2, 1 spp, jitter off; "
          "speed-ups against both off, the median of the rounds' ratios; kernel x: the medians' ratio for the time in JIT kernels)")
    header = (f"{'scene':40s} {'both off s':>10s} {'ERT':>6s} {'ESS':>6s} {'both':>6s} {'x ERT':>6s} {'x ESS':>6s} "
              f"{'x both':>7s} {'kernel x':>9s} {'samples off':>12s} {'on':>9s} {'max |diff|':>11s}")
    print(header + "\n" + "-" * len(header))
    srows = []
    for name, sd in cases:
        keys = [(ess, ert) for ess in (False, True) for ert in (False, True)]
        runs = dict(zip(keys, measure_interleaved(
            [(sd, {"type": "dvr", "jitter": False, "empty_space_skipping": ess, "termination": 0.999 if ert else 1.0})
             for ess, ert in keys], args.repeats)))
        base = runs[False, False][0]
        diff = float(np.abs(runs[False, True][4] - runs[True, True][4]).max())
        row = {"scene": name, "off_s": base, "ert_s": runs[False, True][0], "ess_s": runs[True, False][0],
               "both_s": runs[True, True][0], "samples_off": runs[False, False][3],
               "samples_on": runs[True, True][3], "max_abs_diff": diff}
        off = runs[False, False]
        row.update({"speedup_ert": round_ratio(off, runs[False, True]), "speedup_ess": round_ratio(off, runs[True, False]),
                    "speedup_both": round_ratio(off, runs[True, True]),
                    # skipping alone at the default termination (the image must not change)
                    "speedup": round_ratio(runs[False, True], runs[True, True]),
                    "kernel_off_s": runs[False, False][5], "kernel_both_s": runs[True, True][5],
                    "kernel_speedup_both": runs[False, False][5] / runs[True, True][5]})
        srows.append(row)
        print(f"{name:40s} {base:10.3f} {row['ert_s']:6.3f} {row['ess_s']:6.3f} {row['both_s']:6.3f} "
              f"{row['speedup_ert']:6.2f} {row['speedup_ess']:6.2f} {row['speedup_both']:7.2f} "
              f"{row['kernel_speedup_both']:9.2f} {row['samples_off']:12.4g} {row['samples_on']:9.4g} {diff:11.2g}")
    out["skipping"] = srows
    out["per_core"] = per_core(rows, srows, args.res, machine["threads"])

    # -- macrocell size ----------------------------------------------------------------------------
    sizes = (4, 8, 16)
    print(f"\nMacrocell size (skipping and termination on; median s, and the grid's build time for a "
          "new transfer function)")
    header = f"{'scene':40s} " + " ".join(f"{f'{b}^3 s':>8s} {'build':>6s}" for b in sizes)
    print(header + "\n" + "-" * len(header))
    mrows = []
    for name, sd in cases:
        row = {"scene": name}
        integs = [{"type": "dvr", "jitter": False, "macrocell_size": b} for b in sizes]
        for b, integ, r in zip(sizes, integs, measure_interleaved([(sd, i) for i in integs], args.repeats)):
            row[f"{b}_s"] = r[0]
            row[f"{b}_build_s"] = grid_build_time(sd, integ)
        mrows.append(row)
        print(f"{name:40s} " + " ".join(f"{row[f'{b}_s']:8.3f} {row[f'{b}_build_s']:6.3f}" for b in sizes))
    out["macrocell_size"] = mrows
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"\npeak resident memory of this benchmark: {out['peak_rss_mib']:.0f} MiB")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
