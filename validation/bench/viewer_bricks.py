"""The viewer on resident bricks in a real browser: a volume larger than any one worker's memory,
dragged (``make bench``'s ``viewer-bricks``).

The benchmark's smooth field (:mod:`dvr_mi.validation.bench.bricks`) at 864^3 float32 (2460 MiB)
is written as a Zarr array of 64^3 chunks; ``dask scheduler`` and 8 ``dask worker`` processes
(one thread each, each under a ``memory_limit`` of 1230 MiB) hold it in 16 bricks; ``dvr-mi view
SCENE --bricks 16 --scheduler ADDRESS`` serves the page, which Chromium shows at 512x512 CSS
pixels. A script drags on the image for 5 s (an orbit, a mouse event every 10 ms) after a
warm-up, and measures in the page (as :mod:`dvr_mi.validation.bench.viewer`): frames drawn a
second while dragging, the time from an input event to its frame drawn, the frame sizes the
viewer chose, and from the release to the full-size frame drawn; then each worker's peak memory
and whether any was restarted.

    python -m dvr_mi.validation.bench.viewer_bricks [--size 864] [--workers 8] [--bricks 16] [--limit-mib 1230]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..records import write_json
from ..timing import machine_info
from .bricks import SCENE, TF, peak_mib, stored_mib, write_volume
from .viewer import CHROMIUM, PROBE, measure_drag, release_to, settle, start_viewer, stop


@contextlib.contextmanager
def cli_cluster(folder, workers=2, limit_mib=None, processes=None):
    """A Dask cluster started as users start one: ``dask scheduler`` and ``workers`` ``dask worker``
    processes (one thread each, each under a ``memory_limit`` of ``limit_mib`` MiB where given) on
    127.0.0.1, the scheduler's file in ``folder``; yields the scheduler's address, stops them
    after (``processes``: a list that gets the ``dask worker`` processes, for a test that kills
    one)."""
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    info = os.path.join(str(folder), "scheduler.json")
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    limit = ["--memory-limit", f"{limit_mib}MiB"] if limit_mib else []
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", info], **quiet)]
    try:
        for _ in range(600):
            if os.path.exists(info) and os.path.getsize(info):
                break
            time.sleep(0.1)
        procs += [subprocess.Popen([dask, "worker", "--scheduler-file", info, "--nthreads", "1", "--no-dashboard",
                                    "--host", "127.0.0.1", *limit], **quiet) for _ in range(workers)]
        if processes is not None:
            processes.extend(procs[1:])
        with open(info) as f:
            address = json.load(f)["address"]
        from distributed import Client
        with Client(address) as c:
            c.wait_for_workers(workers, timeout=300)
        yield address
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            p.wait(timeout=60)


def worker_memory(address):
    """(each worker's peak resident memory in MiB, the number of workers)."""
    from distributed import Client
    with Client(address) as c:
        return peak_mib(c), len(c.scheduler_info()["workers"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=864)
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--bricks", type=int, default=16)
    ap.add_argument("--limit-mib", type=int, default=1230)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not os.path.exists(CHROMIUM):
        raise SystemExit(f"bench.viewer_bricks: needs {CHROMIUM}")
    machine = machine_info()
    from playwright.sync_api import sync_playwright
    with tempfile.TemporaryDirectory(prefix="dvr-mi-viewer-bricks-") as tmp:
        volume = os.path.join(tmp, "volume.zarr")
        t = time.perf_counter()
        write_volume(volume, args.size)
        print(f"volume {args.size}^3 float32: {args.size ** 3 * 4 / 2 ** 20:.0f} MiB ({stored_mib(volume):.0f} MiB "
              f"stored as Zarr), written in {time.perf_counter() - t:.1f} s", flush=True)
        scene = os.path.join(tmp, "scene.xml")
        with open(scene, "w") as f:
            f.write(SCENE.format(res=512, half=args.size / 2, volume=volume, tf=TF))
        out = {"machine": machine, "size": args.size, "workers": args.workers, "bricks": args.bricks,
               "memory_limit_mib": args.limit_mib}
        log = tempfile.TemporaryFile("w+")
        with cli_cluster(tmp, args.workers, args.limit_mib) as address:
            t = time.perf_counter()
            proc, url = start_viewer([scene, "--bricks", str(args.bricks), "--scheduler", address], tmp, log)
            out["load_s"] = time.perf_counter() - t
            try:
                with sync_playwright() as p:
                    browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
                    page = browser.new_page(viewport={"width": 1300, "height": 602})
                    page.add_init_script(PROBE)
                    t = time.perf_counter()
                    page.goto(url)
                    settle(page, timeout=600)
                    out["first_still_s"] = time.perf_counter() - t
                    box = page.locator("#view").bounding_box()
                    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

                    def circle(t):
                        return 150 * np.sin(2 * np.pi * t / 2.5), 40 * np.sin(2 * np.pi * t / 1.25)
                    measure_drag(page, cx, cy, 3.0, circle)                      # warm-up: the sizes compiled
                    settle(page, timeout=600)
                    page.evaluate("window.__bench.stages = []")
                    out["orbit"], t_release = measure_drag(page, cx, cy, args.seconds, circle)
                    stages = page.evaluate("window.__bench.stages")
                    out["interactive_sizes"] = sorted({int(re.match(r"(\d+)x", s[4]).group(1)) for s in stages
                                                       if s[2] == "interactive" and s[4]})
                    out["orbit"]["release_to_full_ms"], _ = release_to(page, t_release, "full", timeout=120)
                    settle(page, timeout=600)
                    out["message"] = page.evaluate("window.trame.state.get('message')")
                    browser.close()
            finally:
                stop(proc)
            out["peak_mib"], out["workers_at_end"] = worker_memory(address)
        log.seek(0)
        errors = log.read()
        if "Traceback" in errors:
            print(f"the viewer's stderr:\n{errors[-3000:]}", file=sys.stderr)
    r = out["orbit"]
    print(f"# bricked viewer in Chromium: {args.size}^3 Zarr, {args.bricks} bricks on {args.workers} dask workers "
          f"(1 thread, memory_limit {args.limit_mib} MiB each), still 512x512; {machine['cpu']}, "
          f"{machine['cpus']} cores, {machine['date']}")
    print(f"viewer up in {out['load_s']:.1f} s (bricks loaded), first still frame {out['first_still_s']:.1f} s")
    print("| drag (5 s) | frames/s shown | event to frame, median ms | 95th percentile ms | sizes chosen | "
          "release to full size ms |")
    print("|---|---|---|---|---|---|")
    print(f"| orbit | {r['fps']:.1f} | {r['latency_median_ms']:.0f} | {r['latency_p95_ms']:.0f} | "
          f"{', '.join(map(str, out['interactive_sizes']))} | {r['release_to_full_ms']:.0f} |")
    print(f"workers' peak memory (MiB): {', '.join(f'{v:.0f}' for v in out['peak_mib'])}; "
          f"{out['workers_at_end']} of {args.workers} workers at the end; the page's message: "
          f"{out['message'] or 'none'}")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
