"""Study: the same scene gives the same answer with ``volpath`` and ``dvr``, wherever the grid sits.

Mitsuba's media are empty outside their grid's bounding box and clamp to the edge values inside
it; a medium is seen only inside its bounding shape; a ``tfmedium`` is empty where its own
``clip_planes`` and ``crop`` cut it (``dvr`` cuts its segments there). Smoke and simulation grids are routinely
placed inside a larger shape, across one, rotated or scaled. Each placement below is rendered
with ``volpath`` and with a converged ``dvr`` (empty-space skipping on, its default), changing
only the integrator, for a ``heterogeneous`` medium and a ``tfmedium`` on the same grid,
absorption only (albedo 0 / a black transfer function under a constant environment; ``volpath``
with ``max_depth`` 64) and with single scattering (a directional light; ``volpath`` with
``max_depth`` 2 at 4x the samples, as in the single-scattering study). The statistics are the
absorption study's (:mod:`dvr_mi.validation.volpath_comparison`): Welch's t per pixel over K independent
renders of each, Bonferroni-corrected, mean and spread of t, bias with its 95 % interval.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid

from ..records import FULL, StudyResult
from ..scenes import BLACK_TF, COLOURED_TF, VOLPATH_SPP_FACTOR, sensor
from ..volpath_comparison import binomial_ok, luminance, run_comparisons

BACKGROUND = 0.8
#: A narrower view than the other studies': the smaller grids fill more of the image.
FOV = 24
SUN = {"type": "directional", "direction": [-1, -0.5, -1], "irradiance": 2.0}


def T():
    """An identity ScalarTransform4f of the current variant (the module imports before one is set)."""
    return mi.ScalarTransform4f()


def box(lo, hi):
    """to_world of a gridvolume filling the box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return T().translate(lo.tolist()).scale((hi - lo).tolist())


def cube(lo, hi):
    """to_world of Mitsuba's cube ([-1, 1]^3) covering [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return T().translate(((lo + hi) / 2).tolist()).scale(((hi - lo) / 2).tolist())


@dataclass
class Body:
    """A bounding shape and the grid of the medium inside it."""
    shape: dict                  # shape dict without bsdf / media
    grid: object                 # the gridvolume's to_world
    n: int = 32                  # grid resolution (Marschner-Lobb)
    scale: float = 1.0           # the medium's ``scale``
    inside_of: int = None        # index of the body this one sits in (its exterior medium)
    cuts: dict = None            # a tfmedium's own clip_planes / crop (a heterogeneous medium has none)


def placements():
    """name -> the bodies of the scene (their order is their ids: body 0 is "medium0", ...)."""
    return {
        "grid fills the shape": [Body({"type": "cube"}, box([-1] * 3, [1] * 3))],
        "grid inside a larger shape": [Body({"type": "cube"}, box([-0.6] * 3, [0.6] * 3))],
        "grid partly outside the shape": [Body({"type": "cube"}, box([-0.5] * 3, [1.5] * 3), n=48, scale=1.5)],
        "rotated grid": [Body({"type": "cube"}, T().rotate([2 ** -0.5, 2 ** -0.5, 0], 35) @ box([-0.6] * 3, [0.6] * 3))],
        "non-uniformly scaled grid": [Body({"type": "cube"}, box([-0.9, -0.4, -0.7], [0.9, 0.4, 0.7]))],
        "shape smaller than its grid": [Body({"type": "sphere", "radius": 0.75}, box([-1] * 3, [1] * 3))],
        "two media, disjoint": [Body({"type": "cube", "to_world": cube([-1, -0.5, -0.5], [-0.1, 0.5, 0.5])},
                                     box([-1, -0.5, -0.5], [-0.1, 0.5, 0.5]), n=16),
                                Body({"type": "cube", "to_world": cube([0.1, -0.5, -0.5], [1, 0.5, 0.5])},
                                     box([0.3, -0.7, -0.3], [1.2, 0.3, 0.6]), n=24)],
        "two media, one inside the other": [Body({"type": "cube"}, box([-1] * 3, [1] * 3), n=24),
                                            Body({"type": "sphere", "radius": 0.55}, box([-0.5] * 3, [0.5] * 3),
                                                 n=16, scale=3.0, inside_of=0)],
        "scale 4": [Body({"type": "cube"}, box([-0.8] * 3, [1.2] * 3), scale=4.0)],
        "cut by a plane and cropped": [Body({"type": "cube"}, box([-1] * 3, [1] * 3), scale=1.5,
                                            cuts={"clip_planes": "0.1 0 0 -1 0.3 0.2", "crop": "0 0.15 0 1 1 0.8"})],
    }


def bodies_dict(bodies, medium):
    """The scene-dict entries of bodies: medium i (``medium(body)``) as id "medium<i>", and each
    null-BSDF shape bounding its medium, with the medium of the body it sits in outside it."""
    d = {}
    for i, body in enumerate(bodies):
        d[f"medium{i}"] = dict(medium(body), id=f"medium{i}")
    for i, body in enumerate(bodies):
        shape = dict(body.shape, bsdf={"type": "null"}, interior={"type": "ref", "id": f"medium{i}"})
        if body.inside_of is not None:
            shape["exterior"] = {"type": "ref", "id": f"medium{body.inside_of}"}
        d[f"body{i}"] = shape
    return d


KINDS = ("heterogeneous", "tfmedium")
PHYSICS = ("absorption", "single scattering")


@dataclass
class PlacementCase:
    placement: str
    kind: str          # "heterogeneous" or "tfmedium"
    physics: str       # "absorption" or "single scattering"

    @property
    def name(self):
        return f"{self.placement}, {self.kind}, {self.physics}"

    @property
    def bodies(self):
        return placements()[self.placement]

    def medium(self, body):
        grid = {"type": "gridvolume", "to_world": body.grid,
                "data": mi.TensorXf(marschner_lobb_grid(body.n).astype(np.float32)[..., None])}
        absorbing = self.physics == "absorption"
        if self.kind == "heterogeneous":
            return {"type": "heterogeneous", "albedo": 0.0 if absorbing else 0.8, "scale": body.scale,
                    "sigma_t": grid}
        return {"type": "tfmedium", "data": grid, "scale": body.scale,
                "transfer_function": BLACK_TF if absorbing else COLOURED_TF, **(body.cuts or {})}

    def voxel(self):
        """The smallest voxel edge of the scene's grids."""
        edges = []
        for b in self.bodies:
            lin = np.array(b.grid.matrix, np.float64)[:3, :3]
            edges += [np.linalg.norm(lin[:, i]) / b.n for i in range(3)]
        return float(min(edges))

    def scene(self, integrator, res, spp=1, copies=1):
        """The scene; only ``integrator`` differs between dvr and volpath (``copies``: of the
        camera, :func:`dvr_mi.validation.scenes.sensor`)."""
        d = {"type": "scene", "integrator": integrator,
             "sensor": sensor("perspective_oblique", res, spp, fov=FOV, copies=copies)}
        if self.physics == "absorption":
            d["env"] = {"type": "constant", "radiance": BACKGROUND}
        else:
            d["sun"] = SUN
        d.update(bodies_dict(self.bodies, self.medium))
        return mi.load_dict(d)

    def volpath(self):
        return {"type": "volpath", "max_depth": 64 if self.physics == "absorption" else 2}

    def dvr(self):
        """Converged far below volpath's noise (jitter on): 1/8 voxel for absorption, 1/4 for
        single scattering (as the absorption and single-scattering studies)."""
        if self.physics == "absorption":
            return {"type": "dvr", "step_size": self.voxel() / 8, "termination": 1.0}
        return {"type": "dvr", "shading": "single_scatter", "step_size": self.voxel() / 4, "termination": 1.0}


def mean_t_z(s):
    """z-score of the mean of a comparison's N per-pixel t statistics (0 when nothing was tested)."""
    return float(s["mean_t"] * np.sqrt(s["pixels"]) / max(s["std_t"], 1e-12)) if s["pixels"] else 0.0


def cases(mode=None, only=None):
    """Every placement x medium kind x physics (or only the placements named in ``only``; a cut
    placement with ``tfmedium`` alone, whose cuts ``volpath`` sees as empty space). The quick run
    takes each placement once, the (kind, physics) pairs in turn, so that every placement, both
    kinds and both physics are tested (10 cases of the full run's 38)."""
    names = list(only or placements())
    cut = {p for p, bodies in placements().items() if any(b.cuts for b in bodies)}     # tfmedium only
    if mode == FULL or only:
        return [PlacementCase(p, k, ph) for p in names for k in KINDS for ph in PHYSICS
                if p not in cut or k == "tfmedium"]
    return [PlacementCase(p, "tfmedium" if p in cut else KINDS[i % 2], PHYSICS[(i // 2) % 2])
            for i, p in enumerate(names)]


def run(mode, progress=None, out_dir=None, only=None):
    res = StudyResult("placement", "Grid placement: volpath against dvr wherever the grid sits (z/t-test)")
    img_res = 24 if mode == FULL else 16
    K, spp = (64, 16) if mode == FULL else (32, 16)
    bg = float(luminance(np.array([BACKGROUND] * 3)))
    # scenes made one case at a time: every live medium is an instance in each medium call's
    # dispatch, so 72 scenes alive at once made each render five times slower
    comparisons = ((c.name, c.scene(c.volpath(), img_res, spp if c.physics == "absorption" else VOLPATH_SPP_FACTOR * spp,
                                    copies=K),
                    c.scene(c.dvr(), img_res, spp, copies=K // 4),
                    (lambda dv: binomial_ok(dv.mean(0), bg, K * spp)) if c.physics == "absorption" else None)
                   for c in cases(mode, only))
    run_comparisons(res, "placement", comparisons, img_res, K, spp, progress)
    done = cases(mode, only)
    z = {c.name: mean_t_z(res.data[c.name]) for c in done}
    worst = max(z, key=lambda name: abs(z[name]))
    res.data["worst_z_of_mean_t"] = {"z": z[worst], "case": worst}
    # the mean transmittance of each absorption-only image, both integrators
    res.tables["placement: mean transmittance (absorption)"] = (
        ["case", "volpath", "dvr", "z of mean t"],
        [[c.name, res.data[c.name]["mean_volpath"] / bg, res.data[c.name]["mean_dvr"] / bg, z[c.name]]
         for c in done if c.physics == "absorption"])
    res.data["volpath_spp_single_scattering"] = VOLPATH_SPP_FACTOR * spp
    return res


def count(mode):
    return len(cases(mode))
