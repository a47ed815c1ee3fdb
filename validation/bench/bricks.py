"""Sort-last rendering on Dask with resident bricks: a 512^3 float32 volume (512 MiB, a .npy file)
rendered at 512^2 in bricks on a LocalCluster of 1 and of 2 workers
(:class:`dvr_mi.bricked.BrickedRenderer`), against the single-process render of the same scene (its
memory and reference image from a fresh process; its warm frames in this process, taken in turn
with the clusters': :class:`SingleFrames`). Prints, per cluster: the time to load the bricks, the first
frame (compiling in every worker), the warm frame (median, the camera turned before each; both
clusters alive, their frames and the single render's in turn, after untimed frames until the
balancing has moved no brick for three frames: :meth:`WarmFrames.settle`), the compositing share of
the warm frame, the pixels the bricks traced (in frames), each worker's peak memory and the
largest difference to the single render, the bricks swapped between workers by their times;
then the ratios to the single process.

With ``--zarr --workers K --limit-mib L`` the volume is a chunked, compressed Zarr array and each
of K workers runs under a ``memory_limit`` of L MiB (a worker over it would be restarted by its
nanny, and its bricks loaded again): a volume larger than any one worker's memory.

A benchmark, not a test: prints a table and writes JSON with --json.

    python -m dvr_mi.validation.bench.bricks [--size 512] [--res 512] [--bricks 8] [--frames 5] [--json out.json]
    python -m dvr_mi.validation.bench.bricks --size 864 --zarr --workers 8 --bricks 48 --limit-mib 1230
    python -m dvr_mi.validation.bench.bricks --threads 1      (scaling as on cores of their own, what two
                                                              one-thread processes at once can give here, the cost model)
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import tempfile
import time

import numpy as np

from ..records import write_json
from ..timing import fresh_process_json, machine_info, timed_once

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
    """The single-process render of the scene file, in this (fresh) process: its time (the median
    of argv[3] warm frames, default 1) and peak memory, the image saved."""
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import dvr_mi.render.plugins  # noqa: F401  (registers dvr and tfmedium)
    if len(argv) > 2 and int(argv[2]):
        dr.set_thread_count(int(argv[2]))
    scene = mi.load_file(argv[0])
    timed_once(lambda: mi.render(scene))
    times = []
    for _ in range(int(argv[3]) if len(argv) > 3 else 1):
        t, img = timed_once(lambda: mi.render(scene, seed=0))
        times.append(t)
    seconds = float(np.median(times))
    np.save(argv[1], np.array(img))
    print(json.dumps({"seconds": seconds, "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
    return 0


def write_volume(path, n, chunk=64):
    """A smooth n^3 field (sums of sines, in [0, 1]) written slab by slab to a .npy file, or
    to a Zarr array (``path`` ending in .zarr: chunks of ``chunk``^3, Zarr's default
    compression)."""
    if path.endswith(".zarr"):
        import zarr
        out = zarr.create_array(path, shape=(n, n, n), chunks=(chunk,) * 3, dtype="float32")
    else:
        out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(n, n, n))
    x = (np.arange(n) + 0.5) / n * 2 - 1
    X, Y = np.meshgrid(x, x, indexing="xy")
    for k0 in range(0, n, chunk):
        z = x[k0:k0 + chunk, None, None]
        r = np.sqrt(X * X + Y * Y + z * z)
        out[k0:k0 + chunk] = (0.5 + 0.25 * np.cos(6.0 * r) + 0.25 * np.sin(3 * X) * np.cos(2 * Y + z)).astype(np.float32)
    if not path.endswith(".zarr"):
        out.flush()
    del out


def stored_mib(path):
    """MiB a volume file (or a Zarr folder) holds on disk."""
    if os.path.isdir(path):
        return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path) for f in files) / 2 ** 20
    return os.path.getsize(path) / 2 ** 20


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


def side_by_side(scene, folder, frames=5):
    """What two one-thread processes can give on this machine: the single render's warm frame
    (median of ``frames``) alone, then in two processes at once (they share the memory bus and
    the last-level cache); printed, and returned: {alone_s, together_s (each's), ceiling (the
    most two workers can be faster than one: 2 alone / together)}."""
    from concurrent.futures import ThreadPoolExecutor
    out = [os.path.join(folder, f"pair{i}.npy") for i in range(3)]
    alone = fresh_process_json(MODULE, scene, out[0], 1, frames)["seconds"]
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda o: fresh_process_json(MODULE, scene, o, 1, frames)["seconds"], out[1:]))
    ceiling = 2 * alone / max(together)
    print(f"one thread a process, the single render's warm frame: alone {alone:.2f} s, two processes at once "
          f"{', '.join(f'{t:.2f}' for t in together)} s: two workers can be at most {ceiling:.2f}x faster than one")
    return {"alone_s": alone, "together_s": together, "ceiling": ceiling}


class SingleFrames:
    """The single render's warm frames in this process (its Dr.Jit threads), taken in turn with
    the clusters' (:class:`WarmFrames`: the same camera turns, set as a brick sets them,
    :meth:`dvr_mi.distributed.resident.BrickState.use`), so that each ratio of the table is one of
    frames of the same moments; the first frame, untimed, compiles."""

    def __init__(self, scene):
        from dvr_mi.distributed.resident import BrickState
        with open(scene) as f:
            self.state = BrickState(f.read(), [os.path.dirname(os.path.abspath(scene))])
        self.times = []
        self._render(-1)

    def _render(self, i):
        import mitsuba as mi
        from dvr_mi.distributed.resident import Frame
        self.state.use(Frame("", 0, angle=0.02 * (i + 1)))
        return timed_once(lambda: mi.render(self.state.scene, seed=0))[0]

    def frame(self, i):
        self.times.append(self._render(i))

    def median(self):
        return float(np.median(self.times))


class WarmFrames:
    """The warm frames of one cluster's renderer, taken one at a time (:meth:`frame`), so that
    the clusters' frames alternate (the machine's slow phases hit them alike): each frame's
    seconds, the camera turned a little before each (a camera move on resident bricks), its
    compositing seconds, and what the cost model is fitted on: each brick's (traced pixels,
    seconds), each frame's (seconds, its bricks' seconds summed per worker, its composite's
    seconds, its traced pixels, its bricks)."""

    def __init__(self, renderer, spent):
        self.renderer, self.spent = renderer, spent
        self.times, self.composite, self.bricks, self.records = [], 0.0, [], []

    def settle(self, calm=3, most=12):
        """Untimed frames (the camera turned as the timed ones turn it) until the balancing has
        moved no brick for ``calm`` frames in a row (at most ``most`` frames): a swap's two
        reloads, and its bricks' first frames at their new homes, belong to the frames that
        balance, not to the warm ones. The frames it took."""
        r, still = self.renderer, 0
        for n in range(most):
            before = r.balance_moves
            r.set_camera(angle=-0.02 * (n + 1))
            r.whole(r.pieces()[0])
            still = still + 1 if r.balance_moves == before else 0
            if still >= calm:
                break
        return n + 1

    def frame(self, i):
        r = self.renderer
        r.set_camera(angle=0.02 * (i + 1))
        before = self.spent["composite"]
        t0 = time.perf_counter()
        (pieces,) = r.pieces()
        r.whole(pieces)
        self.times.append(time.perf_counter() - t0)
        composite = self.spent["composite"] - before
        self.composite += composite
        per_worker, traced = {}, 0
        for k, p in enumerate(pieces[:-1]):
            pixels = 0 if p.pixels is None else p.pixels.shape[0] * p.pixels.shape[1]
            self.bricks.append((pixels, p.seconds))
            traced += pixels
            home = r.homes.get(k)
            per_worker[home] = per_worker.get(home, 0.0) + p.seconds
        self.records.append((self.times[-1], list(per_worker.values()), composite, traced, len(pieces) - 1))

    def median(self):
        return float(np.median(self.times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--bricks", type=int, default=8)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--limit-mib", type=int, default=0, help="each worker's memory_limit (default: Dask's)")
    ap.add_argument("--zarr", action="store_true", help="store the volume as a chunked, compressed Zarr array")
    ap.add_argument("--threads", type=int, default=0,
                    help="Dr.Jit threads of every process, the single one's and each worker's (default: the cores "
                         "shared out); with 1, workers scale as processes on cores of their own would")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from dvr_mi.distributed.cluster import dask_client
    import dvr_mi.distributed.bricked as B

    folder = tempfile.mkdtemp(prefix="dvr-bricks-")
    volume = os.path.join(folder, "volume.zarr" if args.zarr else "volume.npy")
    t = time.perf_counter()
    write_volume(volume, args.size)
    volume_mib = args.size ** 3 * 4 / 2 ** 20
    print(f"volume {args.size}^3 float32: {volume_mib:.0f} MiB ({stored_mib(volume):.0f} MiB stored as "
          f"{os.path.basename(volume)}), written in {time.perf_counter() - t:.1f} s")
    scene = os.path.join(folder, "scene.xml")
    with open(scene, "w") as f:
        f.write(SCENE.format(res=args.res, half=args.size / 2, volume=volume, tf=TF))

    ref_path = os.path.join(folder, "single.npy")
    single = fresh_process_json(MODULE, scene, ref_path, args.threads)
    ref = np.load(ref_path)[..., :3]
    print(f"single process: {single['seconds']:.2f} s a warm frame, peak {single['peak_mib']:.0f} MiB")
    if args.threads == 1:
        single["side_by_side"] = side_by_side(scene, folder)

    rows, out = [], {"machine": machine_info(), "volume_mib": volume_mib, "size": args.size, "res": args.res,
                     "bricks": args.bricks, "single": single, "memory_limit_mib": args.limit_mib or None,
                     "stored_as": os.path.basename(volume), "stored_mib": stored_mib(volume)}
    spent = {"composite": 0.0}
    measured = {}
    original = B.composite_pieces

    def timed_composite(*a):
        t0 = time.perf_counter()
        r = original(*a)
        spent["composite"] += time.perf_counter() - t0
        return r
    B.composite_pieces = timed_composite
    try:
        with contextlib.ExitStack() as stack:
            runs = []
            for workers in args.workers:
                limit = f"{args.limit_mib}MiB" if args.limit_mib else "auto"
                client = stack.enter_context(dask_client(workers, memory_limit=limit))
                started = set(client.scheduler_info()["workers"])
                t0 = time.perf_counter()
                r = stack.enter_context(B.BrickedRenderer(scene, args.bricks, client))
                if args.threads:
                    r.threads = args.threads
                load_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                img = r.render()                                     # compiles in every worker
                first_s = time.perf_counter() - t0
                err = float(np.max(np.abs(img - ref) / np.maximum(np.abs(ref), 1e-4)))
                runs.append((workers, client, r, started, load_s, first_s, err, WarmFrames(r, spent)))
            if args.threads:
                import drjit as dr
                dr.set_thread_count(args.threads)
            settled = {run[0]: run[-1].settle() for run in runs}
            alone = SingleFrames(scene)
            for i in range(args.frames):                # a frame of the single render and each cluster in turn
                for warm in [alone] + [run[-1] for run in runs]:
                    warm.frame(i)
            single["interleaved_s"] = alone.median()
            for workers, client, r, started, load_s, first_s, err, warm in runs:
                measured[workers] = (warm.bricks, warm.records)
                (pieces,) = r.pieces()
                traced = sum(p.pixels.shape[0] * p.pixels.shape[1] for p in pieces[:-1] if p.pixels is not None)
                peaks = peak_mib(client)
                # a worker over its memory_limit is restarted by its nanny (a new address)
                restarted = len(started - set(client.scheduler_info()["workers"]))
                share, seconds, comp = traced / (args.res * args.res), warm.median(), warm.composite / args.frames
                out[f"workers_{workers}"] = {"load_s": load_s, "first_frame_s": first_s, "seconds": seconds,
                                             "composite_s": comp, "peak_mib": peaks, "max_rel_diff": err,
                                             "pixels_traced_frames": share, "workers_restarted": restarted,
                                             "bricks_swapped": r.balance_moves, "settle_frames": settled[workers],
                                             "frames": [{"seconds": f[0], "workers_bricks_s": f[1], "composite_s": f[2]}
                                                        for f in warm.records]}
                rows.append((workers, load_s, first_s, seconds, comp / seconds, share, peaks, err, restarted,
                             r.balance_moves))
    finally:
        B.composite_pieces = original
    times = {row[0]: row[3] for row in rows}
    if 1 in times:
        out["one_worker_over_single"] = times[1] / single["interleaved_s"]
    if 2 in times:
        out["two_workers_over_single"] = times[2] / single["interleaved_s"]
        out["single_over_two_workers"] = single["interleaved_s"] / times[2]
    if 1 in times and 2 in times:
        out["one_over_two_workers"] = times[1] / times[2]
    print(f"\n{args.bricks} bricks resident, {args.res}^2 frames, warm frame: median of {args.frames}, "
          f"the camera turned before each, the clusters' frames in turn")
    print(f"{'workers':>8} {'load s':>7} {'1st frame s':>12} {'warm frame s':>13} {'compositing':>12} "
          f"{'pixels traced':>14} {'peak MiB per worker':>24} {'max rel diff':>13} {'restarted':>10} {'swapped':>8}")
    for w, ls, fs, s, c, px, p, e, rs, mv in rows:
        print(f"{w:>8} {ls:>7.2f} {fs:>12.2f} {s:>13.2f} {100 * c:>11.1f}% {px:>13.2f}x "
              f"{', '.join(f'{x:.0f}' for x in p):>24} {e:>13.2e} {rs:>10} {mv:>8}")
    limit = f", each worker's memory_limit {args.limit_mib} MiB" if args.limit_mib else ""
    print(f"single process {single['interleaved_s']:.2f} s a warm frame, its frames in turn with the clusters' "
          f"({single['seconds']:.2f} s in a fresh process before them; volume {volume_mib:.0f} MiB{limit}); "
          + "; ".join(f"{k.replace('_', ' ')} = {v:.2f}" for k, v in out.items() if k.endswith(("_single", "_workers"))))
    out["model"] = model_table(measured, times, args)
    if args.json:
        write_json(args.json, out)
    return out


def model_table(measured, times, args):
    """The cost model (:mod:`dvr_mi.validation.bench.brick_model`) fitted on every measured frame,
    its prediction for the measured worker counts beside the measurement, and for 16 and 64
    workers (a brick each) on machines of those cores; printed, and returned for the JSON."""
    from dvr_mi.media.bricks import layout
    from . import brick_model
    frame_pixels = args.res * args.res
    model = brick_model.fit([b for bricks, _ in measured.values() for b in bricks],
                            [f for _, records in measured.values() for f in records], frame_pixels)
    n = args.size
    box = ([-n / 2] * 3, [n / 2] * 3)
    camera = ((820, 610, 820), (0, 0, 0), (0, 0, 1), 35.0)
    rows = []
    for workers in sorted(set(measured) | {16, 64}):
        count = args.bricks if workers in measured else workers
        pixels = brick_model.rectangles([(b, (n, n, n)) for b in layout(count, (n, n, n))], box, camera, args.res)
        rows.append({"workers": workers, "bricks": count, "predicted_s": model.frame(pixels, workers, frame_pixels),
                     "measured_s": times.get(workers)})
    print(f"\ncost model (one thread a worker{'' if args.threads == 1 else ': NOT the run above'}): brick "
          f"{model.a * 1e3:.1f} ms + {model.b * 1e9:.1f} ns a traced pixel; composite {model.c * 1e9:.1f} ns a "
          f"pixel; {model.t * 1e3:.1f} ms a task")
    for r in rows:
        m = r["measured_s"]
        print(f"  {r['workers']:>3} workers, {r['bricks']:>3} bricks: predicted {r['predicted_s']:.3f} s"
              + (f", measured {m:.3f} s ({100 * (r['predicted_s'] / m - 1):+.0f} %)" if m else ""))
    return {"constants": model.__dict__, "rows": rows}


if __name__ == "__main__":
    main()
