"""The blend modes on the CT head: what each costs in dvr, with and without what it leaves out,
against a composite frame, and next to VTK's ``vtkFixedPointVolumeRayCastMapper`` blending the
same data, transfer function, camera, image size and sample distance (maximum and minimum with
opacity 1, so that VTK's pixel is the colour of the value, as dvr's). A benchmark, not a test.

Prints a table, per case: seconds per frame (median of repeats after a first frame, in this
process), the ratio of the same frame without its skipping or early termination, VTK's time and
VTK / dvr, and the mean CIEDE2000 between the two images (VTK's additive blend is another
quantity than dvr's X-ray, the optical depth's exp(-depth): time only).

    python -m dvr_mi.validation.bench.blends [--res 512] [--json build/blends.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

import dvr_mi  # noqa: F401
import mitsuba as mi

from ..metrics import mean_ciede2000
from ..peers import vtk_peer
from ..timing import machine_info, timed
from .compare_vtk import CAMERA, CT, SCENE, ct_head

#: (name, dvr parameters, the same frame without what the case leaves out (None: nothing to
#: leave), VTK's blend mode or None).
CASES = (
    ("composite", {}, {"empty_space_skipping": False, "termination": 1.0}, "composite"),
    ("maximum", {"blend": "maximum"}, None, "maximum"),
    ("maximum, split", {"blend": "maximum", "quadrature": "split"}, None, None),
    ("minimum", {"blend": "minimum"}, None, "minimum"),
    ("average", {"blend": "average"}, None, None),
    ("additive", {"blend": "additive"}, {"empty_space_skipping": False}, "additive"),
    ("isosurface 400, phong", {"blend": "isosurface", "iso_values": "400", "shading": "phong"},
     {"empty_space_skipping": False}, None),
    ("isosurface 400, split, phong", {"blend": "isosurface", "iso_values": "400", "shading": "phong",
                                      "quadrature": "split"}, {"empty_space_skipping": False}, None),
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not os.path.exists(CT):
        print("CT head absent: apt-get install invesalius-examples")
        return 0
    mi.set_variant("llvm_ad_rgb")
    vol, tf, step = ct_head()
    scene = mi.load_file(SCENE, spp="1", res=str(args.res))
    seeds = iter(range(10_000))

    def frame(params):
        """(s/frame, the image at seed 0: the same pixel positions in every case)."""
        integ = mi.load_dict({"type": "dvr", "jitter": False, "step_size": step, **params})
        t, _, _ = timed(lambda: mi.render(scene, integrator=integ, seed=next(seeds)), args.repeats)
        return t, np.array(mi.render(scene, integrator=integ, seed=0), np.float64)
    rows = []
    for name, params, without, vtk_blend in CASES:
        t, ours = frame(params)
        row = {"case": name, "dvr_s": t}
        if without is not None:
            t0, plain = frame({**params, **without})
            row["without_s"], row["without_over_with"] = t0, t0 / t
            row["same_image"] = bool(np.array_equal(plain, ours)) if name != "composite" else None
        if vtk_blend is not None and vtk_peer.available():
            theirs, t_vtk = vtk_peer.render(vol, tf, **CAMERA, res=args.res, sample_distance=step, background=0.02,
                                            repeats=args.repeats, blend=vtk_blend)
            row["vtk_s"], row["vtk_over_dvr"] = t_vtk, t_vtk / t
            if vtk_blend != "additive":
                row["mean_ciede2000"] = mean_ciede2000(ours, theirs)
        rows.append(row)
    composite = rows[0]["dvr_s"]
    print(f"CT head {vol.resolution} ({step:.4f} mm steps), {args.res}x{args.res}, 1 ray/pixel, "
          f"{machine_info()['cpu']}, {machine_info()['date']}")
    print(f"{'case':30s} {'dvr s':>7s} {'/composite':>10s} {'without s':>10s} {'without/with':>12s} {'same':>5s} "
          f"{'VTK s':>7s} {'VTK/dvr':>8s} {'dE2000':>7s}")

    def cell(row, key, fmt, width):
        return f"{row[key]:{width}{fmt}}" if row.get(key) is not None else " " * (width - 1) + "-"
    for r in rows:
        same = {True: "yes", False: "NO", None: "-"}[r.get("same_image")]
        print(f"{r['case']:30s} {r['dvr_s']:7.3f} {r['dvr_s'] / composite:10.2f} {cell(r, 'without_s', '.3f', 10)} "
              f"{cell(r, 'without_over_with', '.2f', 12)} {same:>5s} {cell(r, 'vtk_s', '.3f', 7)} "
              f"{cell(r, 'vtk_over_dvr', '.2f', 8)} {cell(r, 'mean_ciede2000', '.2f', 7)}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            json.dump({"machine": machine_info(), "res": args.res, "step": step, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
