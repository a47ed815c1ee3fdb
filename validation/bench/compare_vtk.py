"""dvr next to VTK's vtkFixedPointVolumeRayCastMapper on the CT head: same data, transfer
function, camera, light, image size and sample distance; emission-only and Phong-shaded.

Prints a table (time per frame, after a first frame, both in this process, timed in turn: each
round renders one frame with dvr traced by ``mi.render``, one frozen with
:class:`dvr_mi.render.frozen.FrozenRenderer` (its image must equal the traced one) and one with
VTK; medians over the rounds, and the median and least of the rounds' VTK/frozen ratios; mean
CIEDE2000 between the two renderers' images) and writes the images. A benchmark, not a test.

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
from ..timing import machine_info, timed_once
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


class Case:
    """One case of the comparison (``image``: its images' file name stem): the dvr scene and
    integrator, its frozen frame and VTK's mapper of the same scene, timed a round at a time
    (:meth:`round`: one frame traced with ``mi.render``, one frozen, one VTK), so that every
    case's frames alternate with every other's and the machine's slow phases hit them all alike."""

    def __init__(self, name, image, scene, integ, peer):
        self.name, self.image, self.scene, self.integ, self.peer = name, image, scene, integ, peer
        self.frames = FrozenRenderer(scene, integrator=integ)
        for _ in range(2):                     # records (twice: see FrozenRenderer)
            self.frames.render(seed=0)
        timed_once(lambda: mi.render(scene, integrator=integ, seed=0))    # compiles the traced frame
        self.seeds, self.rounds = iter(range(1, 10_000)), []

    def round(self):
        traced, _ = timed_once(lambda: mi.render(self.scene, integrator=self.integ, seed=next(self.seeds)))
        self.rounds.append((traced, timed_once(lambda: self.frames.render(seed=0))[0], self.peer.frame()))

    def images(self):
        """(dvr's image, VTK's); dvr's frozen frame checked equal to its traced one."""
        traced = np.array(mi.render(self.scene, integrator=self.integ, seed=0), dtype=np.float64)
        if not np.array_equal(np.array(self.frames.render(seed=0), dtype=np.float64), traced):
            raise SystemExit(f"compare_vtk: the frozen frame of {self.name} differs from the traced one")
        return traced, self.peer.image()

    def row(self):
        """{dvr_s, dvr_frozen_s, vtk_s: medians over the rounds; vtk_over_frozen: the median of
        the rounds' ratios, and its least}."""
        t = np.array(self.rounds)
        ratios = t[:, 2] / t[:, 1]
        return {"dvr_s": float(np.median(t[:, 0])), "dvr_frozen_s": float(np.median(t[:, 1])),
                "vtk_s": float(np.median(t[:, 2])), "vtk_over_dvr": float(np.median(t[:, 2] / t[:, 0])),
                "vtk_over_frozen": float(np.median(ratios)), "vtk_over_frozen_least": float(ratios.min())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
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
    cases = []
    for shading in ("emission", "phong"):
        # 1 spp, jitter off: one deterministic ray per pixel centre, like VTK
        scene = mi.load_file(SCENE, shading=shading, spp="1", res=str(args.res))
        integ = mi.load_dict({"type": "dvr", "shading": shading, "jitter": False, "step_size": step,
                              "termination": 1 - 1 / 255})
        peer = vtk_peer.VTKPeer(vol, tf, **CAMERA, res=args.res, sample_distance=step, background=0.02,
                                shading=PHONG if shading == "phong" else None, light_direction=LIGHT,
                                light_intensity=1.3)
        cases.append(Case(shading, f"ct_{shading}", scene, integ, peer))
    # Marschner-Lobb 256^3 through the demo transfer function (emission only)
    from dvr_mi.classification.transfer_function import load_transfer_function
    from dvr_mi.volumes.files import load_volume
    ml = load_volume("marschner-lobb:256")   # the generated signal filling [-1, 1]^3
    ml_tf = load_transfer_function(os.path.join(SCENES_DIR, "tf", "marschner_lobb.json"))
    ml_step = 0.5 * 2.0 / 256
    scene = mi.load_file(os.path.join(SCENES_DIR, "demo.xml"), spp="1", res=str(args.res), n="256")
    integ = mi.load_dict({"type": "dvr", "jitter": False, "step_size": ml_step, "termination": 1 - 1 / 255})
    peer = vtk_peer.VTKPeer(ml, ml_tf, origin=(3.2, 2.4, 3.2), target=(0, 0, 0), up=(0, 0, 1), fov_deg=35,
                            res=args.res, sample_distance=ml_step, background=(0.02, 0.02, 0.03))
    cases.append(Case("ML 256^3", "ml256", scene, integ, peer))
    try:
        for _ in range(args.repeats):
            for c in cases:
                c.round()
        rows = []
        for c in cases:
            ours, theirs = c.images()
            for who, im in (("dvr", ours), ("vtk", theirs)):
                mi.util.write_bitmap(os.path.join(args.out, f"{c.image}_{who}.png"), im.astype(np.float32),
                                     write_async=False)
            rows.append({"shading": c.name, **c.row(), "mean_ciede2000": mean_ciede2000(ours, theirs)})
        emission, phong = (np.array(c.rounds) for c in cases[:2])
        shading_cost = {"dvr_frozen": float(np.median(phong[:, 1] / emission[:, 1])),
                        "vtk": float(np.median(phong[:, 2] / emission[:, 2]))}
    finally:
        for c in cases:
            c.peer.close()
    print(f"CT head {vol.resolution} ({step:.4f} mm) and Marschner-Lobb 256^3 ({ml_step:.5f}), "
          f"{args.res}x{args.res}, 1 ray/pixel")
    print(f"timed in turn, a frame of each renderer and case per round, {args.repeats} rounds (medians; VTK/frozen: the median "
          f"of the rounds' ratios, and the least)")
    print(f"{'case':10s} {'dvr s/frame':>12s} {'frozen':>8s} {'VTK s/frame':>12s} {'VTK/dvr':>8s} "
          f"{'VTK/frozen':>11s} {'least':>6s} {'mean dE2000':>12s}")
    for r in rows:
        print(f"{r['shading']:10s} {r['dvr_s']:12.3f} {r['dvr_frozen_s']:8.3f} {r['vtk_s']:12.3f} {r['vtk_over_dvr']:8.2f} "
              f"{r['vtk_over_frozen']:11.2f} {r['vtk_over_frozen_least']:6.2f} {r['mean_ciede2000']:12.2f}")
    print(f"Phong over emission on the CT head (the median of the rounds' ratios): frozen dvr "
          f"{shading_cost['dvr_frozen']:.2f}x, VTK {shading_cost['vtk']:.2f}x")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak resident memory of this benchmark (both renderers): {peak:.0f} MiB")
    with open(os.path.join(args.out, "compare_vtk.json"), "w") as f:
        json.dump({"machine": machine_info(), "res": args.res, "step": step, "rows": rows,
                   "phong_over_emission": shading_cost, "peak_rss_mib": peak},
                  f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
