"""What the validator's studies share: metrics, timing, scene pieces, the result record."""
from __future__ import annotations

import os
import platform
import statistics
import time
from dataclasses import dataclass, field

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

QUICK, FULL = "quick", "full"


# -- results ----------------------------------------------------------------------------------
@dataclass
class Check:
    """One verdict: a measured value against a bound."""
    name: str
    value: float
    bound: float
    passed: bool
    detail: str = ""

    def as_dict(self):
        return {"name": self.name, "value": float(self.value), "bound": float(self.bound),
                "passed": bool(self.passed), "detail": self.detail}


@dataclass
class StudyResult:
    name: str
    title: str
    checks: list = field(default_factory=list)
    tables: dict = field(default_factory=dict)      # name -> (header, rows)
    figures: list = field(default_factory=list)     # file names inside the report folder
    data: dict = field(default_factory=dict)        # every measured number, for the JSON
    seconds: float = 0.0

    @property
    def passed(self):
        return all(c.passed for c in self.checks)

    def check(self, name, value, bound, passed=None, detail=""):
        ok = bool(value <= bound) if passed is None else bool(passed)
        self.checks.append(Check(name, float(value), float(bound), ok, detail))
        return ok

    def as_dict(self):
        return {"name": self.name, "title": self.title, "passed": self.passed,
                "seconds": self.seconds, "checks": [c.as_dict() for c in self.checks],
                "tables": {k: {"header": h, "rows": r} for k, (h, r) in self.tables.items()},
                "figures": self.figures, "data": self.data}


# -- metrics ----------------------------------------------------------------------------------
def relative_rmse(img, ref):
    """RMSE over all pixels and channels divided by the mean of |ref| (linear radiance)."""
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(np.mean(np.abs(ref)), 1e-300))


def relative_errors(img, ref, floor=1e-12):
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    return np.abs(img - ref) / np.maximum(np.abs(ref), floor)


def mean_ciede2000(img, ref):
    """Mean CIEDE2000 difference of two linear-RGB images seen as sRGB (colour-science)."""
    import colour

    def lab(x):
        x = np.clip(np.asarray(x, np.float64), 0.0, None)
        if x.shape[-1] == 1:
            x = np.repeat(x, 3, axis=-1)
        return colour.XYZ_to_Lab(colour.RGB_to_XYZ(x, "sRGB", apply_cctf_decoding=False))
    return float(np.mean(colour.difference.delta_E_CIE2000(lab(img), lab(ref))))


def fit_order(steps, errors):
    """Slope of log(error) against log(step): the convergence order."""
    x, y = np.log(np.asarray(steps, float)), np.log(np.asarray(errors, float))
    return float(np.polyfit(x, y, 1)[0])


# -- timing -----------------------------------------------------------------------------------
def timed(fn, repeats=3):
    """Median wall time of fn() (which must return Dr.Jit arrays to evaluate) over repeats,
    after one untimed call that compiles its kernels. Returns (median s, all times, last value)."""
    value = fn()
    dr.eval(value)
    dr.sync_thread()
    times = []
    for _ in range(repeats):
        dr.sync_thread()
        t = time.perf_counter()
        value = fn()
        dr.eval(value)
        dr.sync_thread()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times, value


def fresh_process_json(code, *args, timeout=1800):
    """Run Python ``code`` with ``args`` in a fresh interpreter (its own peak memory, its own
    kernels) and return the JSON of its last output line; its stderr tail on failure."""
    import json
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def write_json(path, data):
    """Write a benchmark's or study's numbers to ``path`` (its folder created) and say so."""
    import json
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(data, f, indent=1)
    print(f"wrote {path}")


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


# -- scene pieces -----------------------------------------------------------------------------
def unit_cube_to_world():
    """gridvolume to_world filling [-1, 1]^3."""
    return mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)


def sensor(kind, res, spp=1, sampler="independent", fov=35):
    film = {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
            "pixel_format": "rgb"}
    smp = {"type": sampler, "sample_count": spp}
    if kind == "orthographic":
        return {"type": "orthographic", "film": film, "sampler": smp,
                "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0])
                @ mi.ScalarTransform4f().scale([1.5, 1.5, 1])}
    if kind == "perspective":
        return {"type": "perspective", "fov": fov, "film": film, "sampler": smp,
                "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0])}
    if kind == "perspective_oblique":
        return {"type": "perspective", "fov": fov, "film": film, "sampler": smp,
                "to_world": mi.ScalarTransform4f().look_at([3.2, 2.4, 3.2], [0, 0, 0], [0, 0, 1])}
    raise ValueError(f"unknown sensor kind '{kind}'")


def radiancemeter(origin, direction, medium=None):
    """A one-pixel ``radiancemeter`` sensor dict (one sample), optionally inside the medium with
    scene id ``medium``."""
    d = {"type": "radiancemeter", "origin": list(origin), "direction": list(direction),
         "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
         "sampler": {"type": "independent", "sample_count": 1}}
    if medium is not None:
        d["medium"] = {"type": "ref", "id": medium}
    return d


def grid_volume(array):
    """A gridvolume dict over [-1, 1]^3 from a (Z, Y, X) array."""
    return {"type": "gridvolume", "data": mi.TensorXf(np.asarray(array, np.float32)[..., None]),
            "to_world": unit_cube_to_world()}


def pixel_centre_rays(sensor_obj):
    """One ray per pixel centre of a Mitsuba sensor: (o, d) of shape (H * W, 3)."""
    from dvr_mi.references import pixel_rays
    o, d = pixel_rays(sensor_obj, 1)
    return o.reshape(-1, 3), d.reshape(-1, 3)


# -- figures ----------------------------------------------------------------------------------
def subplots(ncols, width=5.0, height=4.0):
    """A matplotlib figure (Agg backend, no display) with ncols axes in one row."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, axes[0]


def finish_axes(ax, xlabel, ylabel, title=None):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def save_figure(fig, out_dir, name, suptitle=None):
    """Save a figure as out_dir/name (PNG) and close it; returns name."""
    import matplotlib.pyplot as plt
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, name), dpi=110)
    plt.close(fig)
    return name
