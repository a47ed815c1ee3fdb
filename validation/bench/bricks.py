"""Sort-last rendering on Dask: a 768^3 float32 volume (1.7 GiB, a .npy file) rendered at 512^2 in
bricks on a LocalCluster whose workers' ``memory_limit`` is below the volume's size, against the
single-process render of the same scene. Prints per-worker peak memory (resident set of each
worker process during the timed render, and during the first render, which compiles the
kernels), the frame times on one and two workers, the 2-worker
efficiency t(1 worker) / (2 t(2 workers)), the compositing share of the frame, and the largest
difference to the single render.

A benchmark, not a test: prints a table and writes JSON with --json.

    python -m dvr_mi.validation.bench.bricks [--size 768] [--res 512] [--bricks 27] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time

import numpy as np

from ..records import write_json
from ..timing import fresh_process_json, machine_info

TF = "0 0 0 0 0; 0.35 0.9 0.5 0.2 0; 0.5 1 0.8 0.4 0.06; 0.65 0.3 0.5 1 0; 1 0 0 0 0"

SCENE = """<scene version="3.0.0">
<integrator type="dvr"><boolean name="jitter" value="false"/><float name="termination" value="1"/></integrator>
<sensor type="perspective"><float name="fov" value="35"/>
 <transform name="to_world"><lookat origin="820, 610, 820" target="0, 0, 0" up="0, 0, 1"/></transform>
 <film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/>
  <rfilter type="box"/><string name="pixel_format" value="rgb"/></film>
 <sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
<emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
<shape type="cube"><transform name="to_world"><scale value="{half}"/></transform><bsdf type="null"/>
 <medium type="tfmedium" name="interior"><string name="filename" value="{volume}"/>
  <string name="transfer_function" value="{tf}"/></medium></shape>
</scene>"""

MODULE = "dvr_mi.validation.bench.bricks"


def child(argv):
    """The single-process render of the scene file, in this (fresh) process: its time and peak memory, the image saved."""
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import dvr_mi.plugins  # noqa: F401  (registers dvr and tfmedium)
    scene = mi.load_file(argv[0])
    img = mi.render(scene); dr.eval(img); dr.sync_thread()
    t = time.perf_counter(); img = mi.render(scene, seed=0); dr.eval(img); dr.sync_thread()
    seconds = time.perf_counter() - t
    np.save(argv[1], np.array(img))
    print(json.dumps({"seconds": seconds, "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
    return 0


def write_volume(path, n):
    """A smooth n^3 field (sums of sines, in [0, 1]) written slice by slice to a .npy file."""
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(n, n, n))
    x = (np.arange(n) + 0.5) / n * 2 - 1
    X, Y = np.meshgrid(x, x, indexing="xy")
    for k in range(n):
        z = x[k]
        r = np.sqrt(X * X + Y * Y + z * z)
        out[k] = (0.5 + 0.25 * np.cos(6.0 * r) + 0.25 * np.sin(3 * X) * np.cos(2 * Y + z)).astype(np.float32)
    out.flush()
    del out


def _peak():
    """This process's peak resident memory since the last :func:`_reset_peak` (MiB)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM")) / 1024


def _reset_peak():
    """Restart the peak-memory count (Linux: 5 > /proc/self/clear_refs)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def peak_mib(client):
    """Peak resident memory of each worker process (MiB)."""
    return sorted(client.run(_peak).values())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=768)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--bricks", type=int, default=27)
    ap.add_argument("--limit-mib", type=int, default=0, help="worker memory_limit (default: 0.9 x the volume)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from dvr_mi.distributed import composite, dask_client, render_bricked
    import dvr_mi.distributed as D

    folder = tempfile.mkdtemp(prefix="dvr-bricks-")
    volume = os.path.join(folder, "volume.npy")
    t = time.perf_counter()
    write_volume(volume, args.size)
    volume_mib = os.path.getsize(volume) / 2 ** 20
    print(f"volume {args.size}^3 float32: {volume_mib:.0f} MiB, written in {time.perf_counter() - t:.1f} s")
    scene = os.path.join(folder, "scene.xml")
    with open(scene, "w") as f:
        f.write(SCENE.format(res=args.res, half=args.size / 2, volume=volume, tf=TF))

    ref_path = os.path.join(folder, "single.npy")
    single = fresh_process_json(MODULE, scene, ref_path)
    ref = np.load(ref_path)[..., :3]
    print(f"single process: {single['seconds']:.2f} s, peak {single['peak_mib']:.0f} MiB")

    limit = args.limit_mib or int(0.9 * volume_mib)
    rows, out = [], {"machine": machine_info(), "volume_mib": volume_mib, "size": args.size, "res": args.res,
                     "bricks": args.bricks, "memory_limit_mib": limit, "single": single}
    # time spent compositing, measured in the coordinator
    spent = {"composite": 0.0}
    original = D.composite

    def timed_composite(*a):
        t0 = time.perf_counter()
        r = original(*a)
        spent["composite"] += time.perf_counter() - t0
        return r
    D.composite = timed_composite
    try:
        for workers in (1, 2):
            with dask_client(workers, memory_limit=f"{limit}MiB") as client:
                render_bricked(scene, args.bricks, client=client)              # compile in every worker
                compile_peaks = peak_mib(client)
                client.run(_reset_peak)
                spent["composite"] = 0.0
                t0 = time.perf_counter()
                img = render_bricked(scene, args.bricks, client=client)
                seconds = time.perf_counter() - t0
                peaks = peak_mib(client)
            err = float(np.max(np.abs(img - ref) / np.maximum(np.abs(ref), 1e-4)))
            out[f"workers_{workers}"] = {"seconds": seconds, "peak_mib": peaks, "first_render_peak_mib": compile_peaks,
                                         "composite_s": spent["composite"], "max_rel_diff": err}
            rows.append((workers, seconds, peaks, compile_peaks, spent["composite"] / seconds, err))
    finally:
        D.composite = original
    eff = rows[0][1] / (2 * rows[1][1])
    out["efficiency_2_workers"] = eff
    print(f"\n{args.bricks} bricks, workers' memory_limit {limit} MiB (volume {volume_mib:.0f} MiB), "
          f"{args.res}^2 frame")
    print(f"{'workers':>8} {'frame s':>8} {'peak MiB per worker':>20} {'(first render)':>15} {'compositing':>12} "
          f"{'max rel diff':>13}")
    for w, s, p, p0, c, e in rows:
        print(f"{w:>8} {s:>8.2f} {', '.join(f'{x:.0f}' for x in p):>20} {', '.join(f'{x:.0f}' for x in p0):>15} "
              f"{100 * c:>11.1f}% {e:>13.2e}")
    print(f"single process {single['seconds']:.2f} s; 2-worker efficiency t1 / (2 t2) = {eff:.2f}")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
