"""``dvr-mi validate``: run the studies, show progress, print a summary, write the report."""
from __future__ import annotations

import sys
import time

from .studies import (analytic, convergence, gradients, inverse, normals, placement, quadrature, single_scatter,
                      stress, time_error, volpath)
from .records import FULL, QUICK
from .timing import machine_info
from .report import write

STUDIES = (analytic, convergence, normals, volpath, single_scatter, placement, stress, time_error, gradients, inverse,
           quadrature)


class Ticks:
    """The studies' progress callback (``progress(what)``, once per check) drawn as the command
    line's progress line (:class:`dvr_mi.core.progress.Progress`: on a terminal, unless quiet)."""

    def __init__(self, total, stream=sys.stderr, enabled=None):
        from dvr_mi.core.progress import Progress
        self.total, self.done = max(total, 1), 0
        self.line = Progress("validate", enabled=enabled, stream=stream, delay=0.0)

    def __call__(self, what):
        self.done += 1
        self.line(min(self.done, self.total), self.total, what[:48])

    def close(self):
        self.line.close()


def run_study(name, mode, out_dir):
    """One study by module name, timed: its result (a Dask task of ``--scheduler``, run where
    the worker is: its renders, its plots in ``out_dir`` on the worker's file system)."""
    import importlib
    import os
    import mitsuba as mi
    if mi.variant() not in ("llvm_ad_rgb", "cuda_ad_rgb"):
        mi.set_variant("llvm_ad_rgb")
    os.makedirs(out_dir, exist_ok=True)
    t = time.perf_counter()
    r = importlib.import_module(name).run(mode, progress=None, out_dir=out_dir)
    r.seconds = time.perf_counter() - t
    return r


def on_cluster(studies, mode, out_dir, scheduler, progress):
    """The studies' results, each study a task on the Dask cluster at ``scheduler`` (in the
    order given; ``progress`` ticks as each one finishes)."""
    import os
    from distributed import Client, as_completed
    with Client(scheduler) as client:
        futures = [client.submit(run_study, s.__name__, mode, os.path.abspath(out_dir), pure=False) for s in studies]
        for fut in as_completed(futures):
            study = studies[futures.index(fut)]
            for _ in range(study.count(mode)):
                progress(study.__name__.rsplit(".", 1)[-1])
        # the timings were taken on the workers: the report names their machine
        machine = next(iter(client.run(machine_info).values()))
        machine["cpu"] += f" (Dask workers at {scheduler})"
        return [f.result() for f in futures], machine


def run(mode=QUICK, out_dir="build/validation", studies=STUDIES, stream=sys.stderr, scheduler=None, quiet=False):
    """Run the studies (here, or each as a task on the Dask cluster at ``scheduler``); returns
    (results, report path, seconds)."""
    import os
    import mitsuba as mi
    os.makedirs(out_dir, exist_ok=True)
    if mi.variant() not in ("llvm_ad_rgb", "cuda_ad_rgb"):
        mi.set_variant("llvm_ad_rgb")
    progress = Ticks(sum(s.count(mode) for s in studies), stream, enabled=False if quiet else None)
    results, t0, machine = [], time.perf_counter(), machine_info()
    if scheduler:
        results, machine = on_cluster(studies, mode, out_dir, scheduler, progress)
        progress.close()
        seconds = time.perf_counter() - t0
        return results, write(out_dir, mode, machine, results, seconds, planned=len(studies)), seconds
    try:
        for study in studies:
            t = time.perf_counter()
            r = study.run(mode, progress=progress, out_dir=out_dir)
            r.seconds = time.perf_counter() - t
            results.append(r)
            # the report so far, after every study: an interrupted run keeps what finished
            write(out_dir, mode, machine, results, time.perf_counter() - t0, planned=len(studies))
    except KeyboardInterrupt:
        progress.close()
        path = write(out_dir, mode, machine, results, time.perf_counter() - t0, planned=len(studies))
        raise Interrupted(results, path) from None
    progress.close()
    seconds = time.perf_counter() - t0
    path = write(out_dir, mode, machine, results, seconds, planned=len(studies))
    return results, path, seconds


class Interrupted(KeyboardInterrupt):
    """The run was interrupted: ``results`` are the studies that finished, ``path`` their report."""

    def __init__(self, results, path):
        super().__init__(f"interrupted after {len(results)} studies; report: {path}")
        self.results, self.path = results, path


def summary(results):
    lines = [f"{'study':64s} {'verdict':8s} {'checks':>7s} {'s':>6s}"]
    for r in results:
        lines.append(f"{r.title[:64]:64s} {'PASS' if r.passed else 'FAIL':8s} "
                     f"{sum(c.passed for c in r.checks):>3d}/{len(r.checks):<3d} {r.seconds:6.1f}")
        for c in r.checks:
            if not c.passed:
                lines.append(f"    failed: {c.name}: {c.value:.3g} (bound {c.bound:.3g}) {c.detail}")
    return "\n".join(lines)


def main(args):
    mode = FULL if args.full else QUICK
    try:
        results, path, seconds = run(mode, args.out, scheduler=getattr(args, "scheduler", None),
                                     quiet=getattr(args, "quiet", False))
    except Interrupted as e:
        print(summary(e.results))
        print(f"INTERRUPTED after {len(e.results)} of {len(STUDIES)} studies; report of those: {e.path}")
        return 130
    print(summary(results))
    print(f"{'PASS' if all(r.passed for r in results) else 'FAIL'} in {seconds:.0f} s; report: {path}")
    return 0 if all(r.passed for r in results) else 1
