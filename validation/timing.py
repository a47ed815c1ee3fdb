"""Timing: the median of repeated renders after compilation, a measurement in a fresh
interpreter (its own peak memory and kernels), and the machine a number was measured on."""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi


def timed_once(fn):
    """(wall seconds, value) of one fn() call (which must return Dr.Jit arrays), its arrays
    evaluated: the work launched before it finished first, its own finished within the time."""
    dr.sync_thread()
    t = time.perf_counter()
    value = fn()
    dr.eval(value)
    dr.sync_thread()
    return time.perf_counter() - t, value


def timed(fn, repeats=3):
    """Median wall time of fn() (which must return Dr.Jit arrays to evaluate) over repeats,
    after one untimed call that compiles its kernels. Returns (median s, all times, last value)."""
    _, value = timed_once(fn)
    times = []
    for _ in range(repeats):
        t, value = timed_once(fn)
        times.append(t)
    return statistics.median(times), times, value


def fresh_process_json(module, *args, timeout=1800):
    """Run ``module.child(args)`` in a fresh interpreter (its own peak memory, its own kernels:
    ``python -m dvr_mi.validation.timing MODULE ARGS``) and return the JSON of its last output
    line; its stderr tail on failure."""
    r = subprocess.run([sys.executable, "-m", __spec__.name, module, *map(str, args)], capture_output=True,
                       text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def machine_info():
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cpus": os.cpu_count(), "threads": dr.thread_count(),
            "platform": platform.platform(), "variant": mi.variant(),
            "llvm": ".".join(map(str, dr.detail.llvm_version())), "mitsuba": mi.__version__,
            "drjit": dr.__version__, "date": time.strftime("%Y-%m-%d %H:%M")}


if __name__ == "__main__":               # the fresh interpreter of fresh_process_json
    import importlib
    sys.exit(importlib.import_module(sys.argv[1]).child(sys.argv[2:]))
