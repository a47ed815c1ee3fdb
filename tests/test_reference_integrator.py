"""The float64 reference integrator: closed forms, its own trilinear interpolation, convergence."""

import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.reference_integrator import AnalyticField, DirectOptics, GridField, TFOptics, reference_radiance
from dvr_mi.validation.references import slabs_radiance
from dvr_mi.classification.transfer_function import parse_inline
from conftest import CT_HEAD
from dvr_mi.validation.scenes import grid_volume
from dvr_mi.validation.studies.convergence import reference_self_check

SHARP_TF = "0 0 0 0 0; 0.45 0.2 0.4 1 0; 0.5 1 0.8 0.2 8; 0.55 0.2 0.4 1 0; 1 0 0 0 0"


def rays(n, seed=0, spread=0.1):
    rng = np.random.default_rng(seed)
    o = np.stack([rng.uniform(-0.9, 0.9, n), rng.uniform(-0.9, 0.9, n), np.full(n, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (n, 1)) + rng.normal(0, spread, (n, 3))
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_against_closed_forms():
    e_const, e_lin = reference_self_check()
    assert e_const < 1e-10 and e_lin < 1e-10


def test_slabs_as_an_analytic_field_with_jumps():
    """Three slabs along z (jumps, declared as planes): exact to round-off."""
    def sigma(x, y, z):
        return np.where(z > 1 / 3, 2.0, np.where(z > -1 / 3, 0.3, 5.0))
    f = AnalyticField(sigma, (-1,) * 3, (1,) * 3, planes_xyz=((), (), (-1 / 3, 1 / 3)), pieces=1)
    o, d = rays(16, spread=0.0)
    L, _, _ = reference_radiance(f, DirectOptics(1.0, (0.5, 0.5, 0.5)), o, d, 0.2)
    ref = slabs_radiance([0.5] * 3, [2.0, 0.3, 5.0], [2 / 3] * 3, 0.2)
    assert np.max(np.abs(L[:, 0] / ref - 1)) < 1e-12


def test_trilinear_matches_mitsuba_gridvolume():
    """Two independent trilinear implementations (cell-centred, clamped) agree, inside and in
    the clamped half-voxel rim."""
    grid = np.random.default_rng(1).random((5, 6, 7))
    vol = mi.load_dict(grid_volume(grid))
    p = np.random.default_rng(2).uniform(-1, 1, (2000, 3))
    it = mi.Interaction3f()
    it.p = mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)])
    ours = GridField(grid, (-1,) * 3, (1,) * 3).value(p)
    np.testing.assert_allclose(ours, np.array(vol.eval_1(it)), atol=2e-6)


def test_converges_on_marschner_lobb_with_a_sharp_transfer_function():
    grid = marschner_lobb_grid(24)
    o, d = rays(256)
    L, tau, err = reference_radiance(GridField(grid, (-1,) * 3, (1,) * 3), TFOptics(parse_inline(SHARP_TF)), o, d, 0.3,
                                     rtol=1e-10)
    assert err < 1e-9
    assert np.all(np.isfinite(L)) and tau.max() > 1.0


def test_dvr_with_fine_steps_approaches_the_reference():
    """The same heterogeneous scene in dvr (1/16 voxel, stratified jitter) and the reference:
    agreement to 1e-4 relative RMSE (dvr's bias is second order with jitter)."""
    grid = marschner_lobb_grid(24)
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": 0.3},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(grid),
                                                "transfer_function": SHARP_TF}}})
    o, d = rays(256)
    ref, _, _ = reference_radiance(GridField(grid, (-1,) * 3, (1,) * 3), TFOptics(parse_inline(SHARP_TF)), o, d, 0.3)
    integ = mi.load_dict({"type": "dvr", "step_size": 2 / 24 / 16, "termination": 1.0})
    L = render_rays(scene, o, d, spp=64, integrator=integ, sampler="stratified")
    rmse = np.sqrt(np.mean((L - ref) ** 2)) / np.mean(ref)
    assert rmse < 1e-4


def _dvr_vs_reference(grid, lo, hi, tf_text, o, d, step, spp=64):
    tf = parse_inline(tf_text)
    vol = {"type": "gridvolume", "data": mi.TensorXf(np.asarray(grid, np.float32)[..., None]),
           "to_world": mi.ScalarTransform4f().translate(list(lo)).scale([h - l for l, h in zip(lo, hi)])}
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": 0.3},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "to_world": mi.ScalarTransform4f().scale(float(max(np.abs(lo).max(), np.abs(hi).max()))),
                                   "interior": {"type": "tfmedium", "data": vol, "transfer_function": tf_text}}})
    ref, _, err = reference_radiance(GridField(grid, lo, hi), TFOptics(tf), o, d, 0.3)
    L = render_rays(scene, o, d, spp=spp, integrator=mi.load_dict({"type": "dvr", "step_size": step, "termination": 1.0}),
                    sampler="stratified")
    return np.sqrt(np.mean((L - ref) ** 2)) / np.mean(ref), err


def test_dvr_approaches_the_reference_on_a_random_field():
    grid = np.random.default_rng(5).random((12, 12, 12))
    o, d = rays(128, seed=6)
    rmse, err = _dvr_vs_reference(grid, (-1,) * 3, (1,) * 3, "0 0 0 0 0; 0.5 0.9 0.4 0.2 3; 1 0.2 0.3 0.9 6", o, d,
                                  2 / 12 / 16)
    assert err < 1e-7 and rmse < 2e-4


@pytest.mark.needs_data(CT_HEAD)
def test_dvr_approaches_the_reference_on_the_ct_head():
    from dvr_mi.volumes.files import load_volume
    v = load_volume(CT_HEAD)
    sub = v.array[::4, ::4, ::4]                       # a quarter-resolution CT keeps the test fast
    lo, hi = v.bbox_min, v.bbox_max
    rng = np.random.default_rng(7)
    o = np.stack([rng.uniform(-80, 80, 64), np.full(64, -400.0), rng.uniform(-50, 50, 64)], 1)
    d = np.tile([0, 1.0, 0], (64, 1))
    tf = "-1024 0 0 0 0; -400 0 0 0 0; -100 0.8 0.5 0.4 0.02; 200 0.8 0.6 0.5 0.0; 600 0.9 0.9 0.8 0.3; 3000 1 1 1 0.5"
    rmse, err = _dvr_vs_reference(sub, lo, hi, tf, o, d, min(v.voxel_size) * 4 / 16)
    assert err < 1e-7 and rmse < 1e-3


def plane_keep(point, normal):
    """The ``keep`` of :func:`reference_radiance` for one clipping plane (the side the normal
    points to), in float64."""
    p, n = np.asarray(point, np.float64), np.asarray(normal, np.float64) / np.linalg.norm(normal)

    def keep(o, d, t0, t1):
        s0, sd = (o - p) @ n, d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -s0 / sd
        t0 = np.where(sd > 0, np.maximum(t0, t), t0)
        t1 = np.where(sd < 0, np.minimum(t1, t), t1)
        t1 = np.where((sd == 0) & (s0 < 0), t0, t1)
        return t0, t1
    return keep


@pytest.mark.needs_data(CT_HEAD)
def test_a_plane_through_the_ct_head_is_the_reference_over_the_cut_segments():
    """An oblique plane through the CT head (quarter resolution), parallel rays jitter off:
    ``split`` (tolerance 1e-6, no early termination) against the float64 reference integrated
    over each ray's part on the kept side, within 1e-5 of the pixel (measured 1.1e-6; 4e-7 uncut); the
    plane does cut (the uncut image differs)."""
    from dvr_mi.volumes.files import load_volume
    v = load_volume(CT_HEAD)
    sub = np.ascontiguousarray(v.array[::4, ::4, ::4])
    lo, hi = v.bbox_min, v.bbox_max
    rng = np.random.default_rng(8)
    o = np.stack([rng.uniform(-80, 80, 96), np.full(96, -400.0), rng.uniform(-50, 50, 96)], 1)
    d = np.tile(np.array([0.1, 1.0, -0.05]) / np.linalg.norm([0.1, 1.0, -0.05]), (96, 1))
    tf_text = "-1024 0 0 0 0; -400 0 0 0 0; -100 0.8 0.5 0.4 0.02; 200 0.8 0.6 0.5 0.0; 600 0.9 0.9 0.8 0.3; 3000 1 1 1 0.5"
    point, normal = (0.0, 10.0, 0.0), (0.3, -1.0, 0.2)               # keeps the half nearer the eye
    vol = {"type": "gridvolume", "data": mi.TensorXf(sub.astype(np.float32)[..., None]),
           "to_world": mi.ScalarTransform4f().translate(list(lo)).scale([h - l for l, h in zip(lo, hi)])}
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": 0.3},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "to_world": mi.ScalarTransform4f().scale(float(max(np.abs(lo).max(), np.abs(hi).max()))),
                                   "interior": {"type": "tfmedium", "data": vol, "transfer_function": tf_text}}})
    planes = " ".join(str(c) for c in (*point, *normal))
    cut = render_rays(scene, o, d, integrator=mi.load_dict({"type": "dvr", "quadrature": "split", "tolerance": 1e-6,
                                                            "jitter": False, "termination": 1.0, "clip_planes": planes}))
    ref, _, err = reference_radiance(GridField(sub, lo, hi), TFOptics(parse_inline(tf_text)), o, d, 0.3,
                                     keep=plane_keep(point, normal))
    assert err < 1e-8
    rel = np.abs(cut - ref) / np.maximum(np.abs(ref), 1e-3)
    assert rel.max() < 1e-5, rel.max()
    whole = render_rays(scene, o, d, integrator=mi.load_dict({"type": "dvr", "quadrature": "split", "jitter": False}))
    assert np.abs(whole - cut).max() > 0.05
