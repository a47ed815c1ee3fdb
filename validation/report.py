"""The validator's report: a Markdown file with tables and PNG figures, and a JSON of every number."""
from __future__ import annotations

import json
import os

import numpy as np


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return "pass" if v else "**FAIL**"
    if isinstance(v, (float, np.floating)):
        return f"{v:.3g}"
    return str(v)


def markdown_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    return x if isinstance(x, (str, type(None))) else str(x)


def write(out_dir, mode, machine, results, seconds, planned=None):
    """Write report.md and results.json into out_dir (through temporary files: a reader never
    sees half a report); returns the report's path. ``planned``: the number of studies the run
    was to have; fewer results make the report say that it is incomplete."""
    os.makedirs(out_dir, exist_ok=True)
    passed = all(r.passed for r in results)
    complete = planned is None or len(results) >= planned
    verdict = ("PASS" if passed else "FAIL") if complete else ("INCOMPLETE" if passed else "FAIL")
    md = [f"# dvr-mi validation report ({mode})", "",
          f"Verdict: **{verdict}** ({sum(r.passed for r in results)}/{len(results)} studies), "
          f"{seconds:.0f} s." + ("" if complete else f" Only {len(results)} of the {planned} studies "
                                                     "finished; the others did not run."), "",
          f"Machine: {machine['cpu']}, {machine['cpus']} CPUs ({machine['threads']} Dr.Jit threads), "
          f"{machine['platform']}; {machine['variant']}, LLVM {machine['llvm']}, Mitsuba {machine['mitsuba']}, "
          f"Dr.Jit {machine['drjit']}; {machine['date']}.", ""]
    md.append(markdown_table(["study", "verdict", "checks passed", "seconds"],
                             [[r.title, r.passed, f"{sum(c.passed for c in r.checks)}/{len(r.checks)}",
                               f"{r.seconds:.1f}"] for r in results]))
    for r in results:
        md += ["", f"## {r.title}", ""]
        for name, (header, rows) in r.tables.items():
            md += [markdown_table(header, rows), ""]
        for fig in r.figures:
            md += [f"![{fig}]({fig})", ""]
        failed = [c for c in r.checks if not c.passed]
        md.append("Checks: " + (f"{len(r.checks)} passed." if not failed else
                                "; ".join(f"**failed** {c.name}: {c.value:.3g} (bound {c.bound:.3g}) {c.detail}"
                                          for c in failed)))
    path = os.path.join(out_dir, "report.md")
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(md) + "\n")
    os.replace(path + ".tmp", path)
    data = os.path.join(out_dir, "results.json")
    with open(data + ".tmp", "w") as f:
        json.dump(_jsonable({"mode": mode, "passed": passed, "complete": complete, "seconds": seconds,
                             "machine": machine, "studies": [r.as_dict() for r in results]}), f, indent=1)
    os.replace(data + ".tmp", data)
    return path
