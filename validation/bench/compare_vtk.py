"""dvr next to VTK's vtkFixedPointVolumeRayCastMapper on the CT head: same data, transfer
function, camera, light, image size and sample distance; emission-only and Phong-shaded.

Prints a table (time per frame, after a first frame, median of repeats, both in this process;
dvr traced with ``mi.render`` and frozen with :class:`dvr_mi.render.frozen.FrozenRenderer`, whose image
must equal the traced one; mean CIEDE2000 between the two renderers' images) and writes the
images. A benchmark, not a test.

    python -m dvr_mi.validation.bench.compare_vtk [--res 512] [--out build]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys

import numpy as np

import dvr_mi  # noqa: F401
import mitsuba as mi

from dvr_mi.render.frozen import FrozenRenderer
from ..peers import vtk_peer
from ..metrics import mean_ciede2000
from ..timing import machine_info, timed
from ..scenes import SCENES_DIR

SCENE = os.path.join(SCENES_DIR, "ct_head.xml")
CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
CAMERA = dict(origin=(250, 560, 250), target=(0, 0, 0), up=(0, 0, 1), fov_deg=30)
LIGHT = (-0.4, -1.0, -0.6)
PHONG = dict(ambient=0.1, diffuse=0.7, specular=0.2, power=10)


def ct_head():
    """(the CT head's volume, the scene's transfer function, half its smallest voxel edge: the
    step both renderers take), in the current variant."""
    from dvr_mi.classification.transfer_function import load_transfer_function
    from dvr_mi.volumes.files import load_volume
    vol = load_volume(CT)
    return vol, load_transfer_function(os.path.join(SCENES_DIR, "tf", "ct_bone_skin.json")), 0.5 * min(vol.voxel_size)


def time_dvr(scene, integ, repeats):
    """(traced s/frame, frozen s/frame, image) of dvr: ``mi.render`` and a frozen frame
    (the same image, checked), medians of ``repeats`` after a first frame."""
    seeds = iter(range(10_000))
    t_traced, _, img = timed(lambda: mi.render(scene, integrator=integ, seed=next(seeds)), repeats)
    frames = FrozenRenderer(scene, integrator=integ)
    frames.render(seed=0)                      # records (timed's untimed call records once more)
    t_frozen, _, frozen = timed(lambda: frames.render(seed=0), repeats)
    traced = np.array(mi.render(scene, integrator=integ, seed=0), dtype=np.float64)
    if not np.array_equal(np.array(frozen, dtype=np.float64), traced):
        raise SystemExit("compare_vtk: the frozen frame differs from the traced one")
    return t_traced, t_frozen, traced


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="build")
    args = ap.parse_args(argv)
    if not os.path.exists(CT):
        print("CT head absent: apt-get install invesalius-examples")
        return 0
    if not vtk_peer.available():
        print("VTK absent: pip install -e '.[bench]'")
        return 0
    mi.set_variant("llvm_ad_rgb")
    vol, tf, step = ct_head()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for shading in ("emission", "phong"):
        # 1 spp, jitter off: one deterministic ray per pixel centre, like VTK
        scene = mi.load_file(SCENE, shading=shading, spp="1", res=str(args.res))
        integ = mi.load_dict({"type": "dvr", "shading": shading, "jitter": False, "step_size": step,
                              "termination": 1 - 1 / 255})
        t_dvr, t_frozen, ours = time_dvr(scene, integ, args.repeats)
        theirs, t_vtk = vtk_peer.render(vol, tf, **CAMERA, res=args.res, sample_distance=step, background=0.02,
                                        shading=PHONG if shading == "phong" else None, light_direction=LIGHT,
                                        light_intensity=1.3, repeats=args.repeats)
        de = mean_ciede2000(ours, theirs)
        for name, im in (("dvr", ours), ("vtk", theirs)):
            mi.util.write_bitmap(os.path.join(args.out, f"ct_{shading}_{name}.png"), im.astype(np.float32),
                                 write_async=False)
        rows.append({"shading": shading, "dvr_s": t_dvr, "dvr_frozen_s": t_frozen, "vtk_s": t_vtk,
                     "vtk_over_dvr": t_vtk / t_dvr, "vtk_over_frozen": t_vtk / t_frozen, "mean_ciede2000": de})
    # Marschner-Lobb 256^3 through the demo transfer function (emission only)
    from dvr_mi.classification.transfer_function import load_transfer_function
    from dvr_mi.volumes.files import load_volume
    ml = load_volume("marschner-lobb:256")   # the generated signal filling [-1, 1]^3
    ml_tf = load_transfer_function(os.path.join(SCENES_DIR, "tf", "marschner_lobb.json"))
    ml_step = 0.5 * 2.0 / 256
    ml_camera = dict(origin=(3.2, 2.4, 3.2), target=(0, 0, 0), up=(0, 0, 1), fov_deg=35)
    scene = mi.load_file(os.path.join(SCENES_DIR, "demo.xml"), spp="1", res=str(args.res), n="256")
    integ = mi.load_dict({"type": "dvr", "jitter": False, "step_size": ml_step, "termination": 1 - 1 / 255})
    t_dvr, t_frozen, ours = time_dvr(scene, integ, args.repeats)
    theirs, t_vtk = vtk_peer.render(ml, ml_tf, **ml_camera, res=args.res, sample_distance=ml_step,
                                    background=(0.02, 0.02, 0.03), repeats=args.repeats)
    for name, im in (("dvr", ours), ("vtk", theirs)):
        mi.util.write_bitmap(os.path.join(args.out, f"ml256_{name}.png"), im.astype(np.float32), write_async=False)
    rows.append({"shading": "ML 256^3", "dvr_s": t_dvr, "dvr_frozen_s": t_frozen, "vtk_s": t_vtk,
                 "vtk_over_dvr": t_vtk / t_dvr, "vtk_over_frozen": t_vtk / t_frozen,
                 "mean_ciede2000": mean_ciede2000(ours, theirs)})
    print(f"CT head {vol.resolution} ({step:.4f} mm) and Marschner-Lobb 256^3 ({ml_step:.5f}), "
          f"{args.res}x{args.res}, 1 ray/pixel")
    print(f"{'case':10s} {'dvr s/frame':>12s} {'frozen':>8s} {'VTK s/frame':>12s} {'VTK/dvr':>8s} "
          f"{'VTK/frozen':>11s} {'mean dE2000':>12s}")
    for r in rows:
        print(f"{r['shading']:10s} {r['dvr_s']:12.3f} {r['dvr_frozen_s']:8.3f} {r['vtk_s']:12.3f} {r['vtk_over_dvr']:8.2f} "
              f"{r['vtk_over_frozen']:11.2f} {r['mean_ciede2000']:12.2f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak resident memory of this benchmark (both renderers): {peak:.0f} MiB")
    with open(os.path.join(args.out, "compare_vtk.json"), "w") as f:
        json.dump({"machine": machine_info(), "res": args.res, "step": step, "rows": rows, "peak_rss_mib": peak},
                  f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
