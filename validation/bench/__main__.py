"""``python -m dvr_mi.validation.bench``: every benchmark of ``make bench``, one after another.

Each benchmark runs in its own interpreter (its own kernels and peak memory); its table passes
through as it prints, above a progress line on a terminal
(``dvr-mi: bench [######------------------] 3/12 benchmarks (lookups) 214.0 s``) that stays
quiet off a terminal and with ``--quiet``. A benchmark that fails is reported and the rest still
run; the exit status is then 1. Ctrl-C ends the run within a second with one line
(``dvr-mi: interrupted``), the running benchmark killed and no partial JSON file (each is
written whole or not at all). ``--only NAME ...`` runs some of them.
"""
from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import time

from dvr_mi.core.interrupts import interruptible
from dvr_mi.core.progress import Progress

#: The benchmarks of ``make bench``: (name, module under this package, its arguments; ``{out}``
#: is the output folder).
BENCHMARKS = (
    ("throughput", "throughput", ["--json", "{out}/bench.json"]),
    ("rules", "rules", ["--json", "{out}/rules.json"]),
    ("lookups", "lookups", ["--json", "{out}/lookups.json"]),
    ("scaling", "scaling", ["--json", "{out}/scaling.json"]),
    ("gradients", "gradients", ["--json", "{out}/gradients.json"]),
    ("gradients-preintegrated", "gradients", ["--quadrature", "preintegrated",
                                              "--json", "{out}/gradients_preintegrated.json"]),
    ("gradients-split", "gradients", ["--quadrature", "split", "--json", "{out}/gradients_split.json"]),
    ("interactive", "interactive", ["--json", "{out}/interactive.json"]),
    ("bricks", "bricks", ["--json", "{out}/bricks.json"]),
    ("bricks-one-thread", "bricks", ["--threads", "1", "--json", "{out}/bricks_threads1.json"]),
    ("cli", "cli", ["--json", "{out}/cli.json"]),
    ("viewer", "viewer", ["--json", "{out}/viewer.json"]),
    ("viewer-bricks", "viewer_bricks", ["--json", "{out}/viewer_bricks.json"]),
    ("compare_vtk", "compare_vtk", ["--out", "{out}"]),
    ("blends", "blends", ["--json", "{out}/blends.json"]),
)


def commands(out, only=None):
    """The benchmarks to run as (name, command line), in order; ``only``: names to keep.

    >>> [name for name, _ in commands("build", ["rules", "cli"])]
    ['rules', 'cli']
    """
    names = [name for name, _, _ in BENCHMARKS]
    unknown = sorted(set(only or ()) - set(names))
    if unknown:
        raise SystemExit(f"dvr-mi bench: unknown benchmark {', '.join(unknown)}; choose from {', '.join(names)}")
    return [(name, [sys.executable, "-m", f"{__package__}.{module}", *(a.format(out=out) for a in args)])
            for name, module, args in BENCHMARKS if not only or name in only]


def run(benchmarks, progress, stdout=None, stderr=None):
    """Run ``benchmarks`` ((name, command line) pairs) in turn, their output relayed line by
    line above ``progress`` (a :class:`dvr_mi.core.progress.Progress`); returns the names of those
    that failed. Each runs in a process group of its own (``start_new_session``), so that the
    terminal's Ctrl-C reaches only this process, which ends the benchmark (:mod:`dvr_mi.core.interrupts`)."""
    stdout, stderr = stdout or sys.stdout, stderr or sys.stderr
    failed = []
    for i, (name, argv) in enumerate(benchmarks):
        unit = f"benchmarks ({name})"
        progress(i, len(benchmarks), unit)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                              start_new_session=True) as child:
            targets = {child.stdout.fileno(): stdout, child.stderr.fileno(): stderr}
            pending = {fd: b"" for fd in targets}
            while pending:
                ready, _, _ = select.select(list(pending), [], [], 0.5)
                for fd in ready:
                    data = os.read(fd, 65536)
                    ended = not data
                    *lines, rest = (pending[fd] + data).split(b"\n")
                    if ended:
                        lines, rest = lines + [rest] if rest else lines, None
                    for line in lines:
                        progress.above(targets[fd], line.decode(errors="replace") + "\n")
                    if ended:
                        del pending[fd]
                    else:
                        pending[fd] = rest
                progress(i, len(benchmarks), unit)   # the clock goes on while a benchmark is silent
            if child.wait() != 0:
                failed.append(name)
                progress.above(stderr, f"dvr-mi bench: {name} failed (exit status {child.returncode})\n")
    progress(len(benchmarks), len(benchmarks), "benchmarks")
    return failed


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m dvr_mi.validation.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build", help="folder of the JSON files and images (default: build)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks, in the usual order")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress line (there is none off a terminal)")
    args = ap.parse_args(argv)
    benchmarks = commands(args.out, args.only)
    start = time.perf_counter()
    with Progress("bench", enabled=False if args.quiet else None, delay=0.0) as progress:
        failed = run(benchmarks, progress)
    minutes = (time.perf_counter() - start) / 60
    if failed:
        print(f"dvr-mi bench: {len(failed)} of {len(benchmarks)} failed ({', '.join(failed)}) "
              f"in {minutes:.1f} min", file=sys.stderr)
        return 1
    print(f"dvr-mi bench: {len(benchmarks)} benchmarks in {minutes:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(interruptible(main))
