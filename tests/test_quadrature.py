"""dvr_mi.rules.quadrature through the integrator: the preintegrated, adaptive and split rules."""
import re

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import scene_path, stepped_split

from dvr_mi.rules.preintegrated import tables as P
from dvr_mi.rules.preintegrated.rule import PreintegratedRule
from dvr_mi.rules.riemann import RiemannRule
from dvr_mi.rules.steps import Segment
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.reference_integrator import GridField, TFOptics, reference_radiance
from dvr_mi.classification.transfer_function import control_points, parse_inline

BG = 0.25
#: zero extinction near both ends of the data range [0, 1] (the grid's clamped borders add nothing)
SHARP = "0 0 0 0 0; 0.45 0.2 0.4 1 0; 0.5 1 0.9 0.3 60; 0.52 0.3 1 0.2 0; 1 0 0 0 0"


def ramp_scene(n=16):
    """A grid 0..1 along x over [-1, 1]^3 (values at voxel centres: linear in x between the
    first and last centres, clamped beyond them)."""
    x = (np.arange(n) + 0.5) / n
    grid = np.broadcast_to(x[None, None, :], (n, n, n)).astype(np.float32)
    return grid, mi.load_dict({
        "type": "scene", "env": {"type": "constant", "radiance": BG},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "transfer_function": SHARP,
                              "data": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None].copy()),
                                       "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})


def exact_ramp(n=16):
    """Float64 radiance along +x: the data run linearly from the first to the last voxel centre
    (the transfer function is 0 beyond), one exact segment."""
    x, v = control_points(parse_inline(SHARP))
    first, last = 0.5 / n, 1 - 0.5 / n
    tau, C, _ = P.segment_integral(P.KnotProfile(x, v, 3, 1.0, mi.Float64), mi.Float64(first), mi.Float64(last),
                                   mi.Float64(2.0 * (last - first)))
    return np.array([C[c][0] for c in range(3)]) + np.exp(-tau[0][0]) * BG


def dvr(**kw):
    return mi.load_dict({"type": "dvr", "jitter": False, "termination": 1.0, **kw})


def axis_rays(count=9):
    y = np.linspace(-0.7, 0.7, count)
    o = np.stack([np.full(count, -3.0), y, 0.3 * y], 1)
    return o, np.tile([1.0, 0.0, 0.0], (count, 1))


@pytest.mark.parametrize("kw", [dict(), dict(jitter=True), dict(compositing="back_to_front"),
                                dict(empty_space_skipping=False), dict(shading="phong")],
                         ids=["plain", "jitter", "back_to_front", "no_skipping", "phong_no_lights"])
def test_preintegrated_is_exact_for_data_linear_along_the_ray(kw):
    """Steps of 2.7 voxels through a band 1/50 of the data range wide, with sigma 60: exact up to
    the table's interpolation, 1.5e-4
    (the Riemann sum at the same step is off by more than 10 %). Phong without lights is the
    ambient term times the colour (ambient weight 0.1 of 1): 0.1 of the emission."""
    _, scene = ramp_scene()
    o, d = axis_rays()
    step = 2.7 * 2.0 / 16
    if kw.get("shading") == "phong":
        return _phong_check(scene, o, d, step)
    ref = exact_ramp()
    got = render_rays(scene, o, d, integrator=dvr(quadrature="preintegrated", step_size=step, **kw),
                      spp=4 if kw.get("jitter") else 1)
    # the 2-D table read bilinearly between its entries (513 per axis): 6.8e-5 measured
    assert np.max(np.abs(got - ref) / ref) <= 1.5e-4, (got, ref)
    riemann = render_rays(scene, o, d, integrator=dvr(step_size=step))
    assert np.max(np.abs(riemann - ref) / ref) > 0.1


def _phong_check(scene, o, d, step):
    e = render_rays(scene, o, d, integrator=dvr(quadrature="preintegrated", step_size=step))
    p = render_rays(scene, o, d, integrator=dvr(quadrature="preintegrated", step_size=step, shading="phong",
                                                ambient=1.0))
    # phong with no lights: k_a I_a c = 0.1 c for every step, so p - T BG = 0.1 (e - T BG)
    tr = render_rays(scene, o, d, integrator=dvr(quadrature="preintegrated", step_size=step, shading="phong",
                                                 ambient=0.0))
    assert np.allclose(p - tr, 0.1 * (e - tr), rtol=1e-5, atol=1e-7)


def test_preintegrated_linear_heterogeneous_medium_is_exact():
    """Mitsuba's heterogeneous medium, sigma_t linear along x (albedo 0): the transmittance is
    exp(-int sigma) exactly (trapezoid of a linear function), at steps of half a voxel (the
    boundaries meet the kinks where the grid's clamped borders begin)."""
    n = 8
    x = (np.arange(n) + 0.5) / n
    sig = np.broadcast_to((1.0 + 3.0 * x)[None, None, :], (n, n, n)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "env": {"type": "constant", "radiance": 1.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(sig[..., None].copy()),
                                          "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    o, d = axis_rays(5)
    got = render_rays(scene, o, d, integrator=dvr(quadrature="preintegrated", step_size=0.125))
    first, last = 1.0 + 3.0 * x[0], 1.0 + 3.0 * x[-1]
    depth = 0.5 / n * 2 * (first + last) + 0.5 * (first + last) * (2.0 - 2.0 / n)
    assert np.allclose(got, np.exp(-depth), rtol=1e-5)


def test_rules_agree_and_preintegration_converges_faster():
    """Marschner-Lobb-like random smooth field, moderate transfer function: at 1/4 voxel the
    pre-integrated error is at most 1/2 of the Riemann sum's, and both converge to the float64
    reference."""
    rng = np.random.default_rng(5)
    n = 12
    grid = rng.uniform(0, 1, (n, n, n)).astype(np.float32)
    tf = "0 0 0 0 0; 0.3 0.1 0.2 0.6 0.5; 0.5 1 0.8 0.3 6; 0.7 0.6 0.2 0.05 0.5; 1 0 0 0 0"
    scene = mi.load_dict({
        "type": "scene", "env": {"type": "constant", "radiance": BG},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "transfer_function": tf,
                              "data": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None]),
                                       "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    o = np.stack([rng.uniform(-0.8, 0.8, 64), rng.uniform(-0.8, 0.8, 64), np.full(64, 3.0)], 1)
    d = np.stack([rng.normal(0, 0.15, 64), rng.normal(0, 0.15, 64), -np.ones(64)], 1)
    ref, _, _ = reference_radiance(GridField(grid, (-1,) * 3, (1,) * 3), TFOptics(parse_inline(tf)), o, d, BG)

    def err(**kw):
        img = render_rays(scene, o, d, integrator=dvr(**kw))
        return np.max(np.abs(img - ref) / np.maximum(ref, 1e-3))
    vox = 2.0 / n
    r, p = err(step_size=vox / 4), err(step_size=vox / 4, quadrature="preintegrated")
    assert p <= 0.5 * r
    assert err(step_size=vox / 16, quadrature="preintegrated") <= 0.25 * p     # second order (x16 ideal)
    for tol in (1e-2, 1e-3):
        assert err(step_size=vox / 2, quadrature="adaptive", tolerance=tol) <= 2 * tol


def test_bad_quadrature_parameters_are_refused():
    with pytest.raises(Exception, match="quadrature.*riemann.*preintegrated.*adaptive"):
        dvr(quadrature="simpson")
    with pytest.raises(Exception, match="tolerance"):
        dvr(quadrature="adaptive", tolerance=0.0)


@pytest.mark.parametrize("rule", ["adaptive"])
def test_the_adaptive_rule_is_not_differentiable(rule):
    _, scene = ramp_scene(4)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("scale"))
    dr.enable_grad(params[key])
    params.update()
    sensor = mi.load_dict({"type": "orthographic", "film": {"type": "hdrfilm", "width": 2, "height": 2}})
    with pytest.raises(NotImplementedError, match=f"quadrature '{rule}' is not differentiable"):
        img = mi.render(scene, params, sensor=sensor, integrator=dvr(quadrature=rule))
        dr.backward(img)


def segment(a, b, dx, u=0.0):
    """A segment [a, b] of a ray along x with step dx and jitter u."""
    ray = mi.Ray3f(mi.Point3f(0.0), mi.Vector3f(1, 0, 0))
    return Segment(ray, mi.UInt32(0), mi.Float(a), mi.Float(b), mi.Float(dx), mi.Float(u))


def steps(rule, seg):
    """(t, h, lo, hi) of every step of the segment, as numpy arrays."""
    st = rule.step(seg, dr.arange(mi.UInt32, rule.num_steps(seg, 1 << 20)[0]))
    return tuple(np.array(x) for x in (st.t, st.h, st.lo, st.hi))


def test_riemann_steps_tile_the_segment():
    rule = RiemannRule()
    a, b, dx = 0.3, 1.7, 0.4
    for u in (0.0, 0.5, 0.999):
        assert rule.num_steps(segment(a, b, dx, u), 1 << 20)[0] == 4
        t, h, *_ = steps(rule, segment(a, b, dx, u))
        assert np.sum(h) == pytest.approx(b - a, rel=1e-6)
        front = a + np.arange(4) * dx
        assert np.all((t >= front - 1e-7) & (t <= front + h + 1e-7))
    t, h, *_ = steps(rule, segment(0.0, 1.0, 0.4, 0.5))
    np.testing.assert_allclose(t, [0.2, 0.6, 0.9], rtol=1e-6)
    np.testing.assert_allclose(h, [0.4, 0.4, 0.2], rtol=1e-6)
    assert rule.num_steps(segment(1.0, 0.5, 0.1), 100)[0] == 0
    assert rule.num_steps(segment(0.0, dr.inf, 0.1), 100)[0] == 100


def test_a_preintegrated_step_belongs_to_the_brick_of_its_back_end():
    """The docstring's worked numbers (boundaries 0, 0.4, 0.8, 1), and on random partitions of
    jittered segments every step is owned by exactly one part."""
    rule = PreintegratedRule()
    seg = segment(0.0, 1.0, 0.4)
    n = rule.num_steps(seg, 100)
    assert [int(rule.first_owned(seg, mi.Float(t), n)[0]) for t in (0.4, 1.0, 0.1, 0.0)] == [1, 3, 0, 0]
    rng = np.random.default_rng(5)
    for _ in range(50):
        a, b, dx, u = 0.0, float(rng.uniform(1, 5)), float(rng.uniform(0.1, 0.7)), float(rng.uniform(0, 1))
        seg = segment(a, b, dx, u)
        n = rule.num_steps(seg, 1000)
        faces = [a] + sorted(rng.uniform(a, b, 3).tolist()) + [b]
        owned = [(int(rule.first_owned(seg, mi.Float(lo), n)[0]), int(rule.first_owned(seg, mi.Float(hi), n)[0]))
                 for lo, hi in zip(faces, faces[1:])]
        assert owned[0][0] == 0 and owned[-1][1] == int(n[0])
        assert all(p[1] == q[0] for p, q in zip(owned, owned[1:]))            # no step twice, none left out


def test_first_at_or_past_counts_the_clipped_last_step():
    """The docstring's worked numbers: samples at 0.8, 1.8, 2.4; past 2.45 there is none."""
    rule = RiemannRule()
    seg = segment(0.0, 2.5, 1.0, 0.8)
    n = rule.num_steps(seg, 100)
    assert [rule.first_at_or_past(seg, mi.Float(t), n)[0] for t in (0.5, 1.0, 2.3, 2.45)] == [0, 1, 2, 3]


def test_preintegrated_steps_run_between_samples():
    rule = PreintegratedRule()
    for u, lo_ref in ((0.0, [0.0, 0.4, 0.8]), (0.5, [0.0, 0.2, 0.6])):
        seg = segment(0.0, 1.0, 0.4, u)
        assert rule.num_steps(seg, 100)[0] == 3
        t, h, lo, hi = steps(rule, seg)
        np.testing.assert_allclose(lo, lo_ref, atol=1e-7)
        np.testing.assert_allclose(hi, lo_ref[1:] + [1.0], atol=1e-7)
        np.testing.assert_allclose(t, 0.5 * (lo + hi), atol=1e-7)
        assert np.sum(h) == pytest.approx(1.0, rel=1e-6)
        # the first step whose back boundary reaches t
        assert rule.index_past(seg, mi.Float(0.5))[0] == 1
    assert rule.num_steps(segment(1.0, 0.5, 0.1), 100)[0] == 0


@pytest.mark.parametrize("kw", [dict(), dict(compositing="back_to_front"), dict(empty_space_skipping=False),
                                dict(step_size=2.7 * 2.0 / 16, stepped=True),
                                dict(step_size=0.3 * 2.0 / 16, stepped=True)],
                         ids=["whole_segments", "back_to_front", "no_skipping", "long_steps", "short_steps"])
def test_split_is_exact_for_the_ramp_at_any_step(kw):
    """The band is split at its control points, so the step does not matter: float32 round-off
    (1e-6 measured) against the float64 closed form, where preintegrated needs its table (1.5e-4);
    whole segments, and the stepped walk (:func:`conftest.stepped_split`)."""
    _, scene = ramp_scene()
    o, d = axis_rays()
    stepped = kw.pop("stepped", False)
    got = render_rays(scene, o, d, integrator=stepped_split(**kw) if stepped else dvr(quadrature="split", **kw))
    ref = exact_ramp()
    assert np.max(np.abs(got - ref) / ref) <= 2e-5, (got, ref)


def test_split_meets_its_tolerance_on_marschner_lobb():
    """Oblique rays through Marschner-Lobb 16^3 and a band 1/50 of the data range wide: every ray
    and channel within the tolerance (1x, relative to max(L, 1e-3)) of the float64 reference
    integrator along the same float32 rays, at tolerances 1e-2 to 1e-6, at the default step of
    one voxel (riemann there is off by more than 10 %)."""
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    from dvr_mi.validation.rays import as_traced
    n = 16
    grid = marschner_lobb_grid(n).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "env": {"type": "constant", "radiance": BG},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "transfer_function": SHARP,
                              "data": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None].copy()),
                                       "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    rng = np.random.default_rng(5)
    o = rng.uniform(-0.9, 0.9, (64, 3)) + [0, 0, -3.0]
    target = rng.uniform(-0.9, 0.9, (64, 3))
    o, d = as_traced(o, target - o)
    ref, _, ref_err = reference_radiance(GridField(grid, (-1, -1, -1), (1, 1, 1)), TFOptics(parse_inline(SHARP)),
                                         o, d, BG, rtol=1e-10, kmax=32)
    assert ref_err < 1e-9

    def worst(**kw):
        got = render_rays(scene, o, d, integrator=dvr(**kw))
        return float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-3)))
    for tol in (1e-2, 1e-4, 1e-6):
        split = worst(quadrature="split", tolerance=tol)
        print(f"split at {tol:g}: worst ray error", split)
        assert split <= tol
    # the stepped walk, steps of several cells: the walk from plane to plane inside a step
    # misses none
    for voxels in (1, 4, 8):
        got = render_rays(scene, o, d, integrator=stepped_split(tolerance=1e-6, step_size=voxels * 2.0 / n))
        split = float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-3)))
        print(f"split at 1e-6, steps of {voxels} voxels: worst ray error", split)
        assert split <= 1e-6
    assert worst(step_size=2.0 / n) > 0.1


def test_split_integrates_a_heterogeneous_medium_exactly():
    """Mitsuba's heterogeneous medium (sigma_t = scale x grid, constant albedo): no control
    points, only the cells split the ray; every ray and channel within 1e-6 of the float64
    reference along the same rays (the albedo as a colour, the extinction scale x data)."""
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    from dvr_mi.validation.rays import as_traced
    grid = marschner_lobb_grid(16).astype(np.float32)
    albedo, scale = [0.9, 0.5, 0.2], 3.0
    scene = mi.load_dict({
        "type": "scene", "env": {"type": "constant", "radiance": BG},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": scale, "albedo": {"type": "rgb", "value": albedo},
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid[..., None].copy()),
                                          "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    rng = np.random.default_rng(8)
    o = rng.uniform(-0.9, 0.9, (64, 3)) + [0, 0, -3.0]
    o, d = as_traced(o, rng.uniform(-0.9, 0.9, (64, 3)) - o)
    lo, hi = float(grid.min()), float(grid.max())
    tf = parse_inline(f"{lo!r} {albedo[0]} {albedo[1]} {albedo[2]} {lo * scale!r}; "
                      f"{hi!r} {albedo[0]} {albedo[1]} {albedo[2]} {hi * scale!r}")
    ref, _, _ = reference_radiance(GridField(grid, (-1, -1, -1), (1, 1, 1)), TFOptics(tf), o, d, BG, rtol=1e-10,
                                   kmax=32)
    got = render_rays(scene, o, d, integrator=dvr(quadrature="split", tolerance=1e-6))
    err = float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-3)))
    print("heterogeneous split: worst ray error", err)
    assert err <= 1e-6


def test_split_refuses_what_it_cannot_split():
    from conftest import error_text
    sensor = mi.load_dict({"type": "orthographic", "film": {"type": "hdrfilm", "width": 2, "height": 2}})
    many = "; ".join(f"{i / 40:g} 1 1 1 {i % 2}" for i in range(41))
    for interior, message in (
            ({"type": "homogeneous", "sigma_t": 1.0}, "quadrature 'split' needs tfmedium or heterogeneous media.*'HomogeneousMedium'"),
            ({"type": "tfmedium", "filename": "marschner-lobb:8", "transfer_function": many},
             "up to 32 control points, this tfmedium's has 41")):
        scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": interior}})
        with pytest.raises(Exception) as e:
            mi.render(scene, sensor=sensor, integrator=dvr(quadrature="split"))
        assert re.search(message, error_text(e.value)), error_text(e.value)


@pytest.mark.parametrize("scene_file", ["constant_cube.xml", "constant_sphere.xml"])
def test_every_rule_renders_mitsubas_homogeneous_rgb_media(scene_file):
    """Mitsuba's own homogeneous medium has an extinction per channel, so a march's transmittance
    is a colour: every rule traces it (the adaptive rule weighs its error by the largest channel)
    and, the medium being constant, gives the Riemann sum's image (each exact here); ``split``,
    which needs a grid to split at, says so."""
    from dvr_mi.rules.quadrature import RULES
    scene = mi.load_file(scene_path(scene_file), res="16")

    def render(rule):
        return np.array(mi.render(scene, integrator=mi.load_dict({"type": "dvr", "quadrature": rule}), seed=0))
    with pytest.raises(RuntimeError) as e:
        render("split")
    assert "quadrature 'split' needs tfmedium or heterogeneous media" in str(e.value.__cause__ or e.value)
    images = {rule: render(rule) for rule in RULES if rule != "split"}
    for rule, img in images.items():
        assert np.isfinite(img).all() and np.abs(img - images["riemann"]).max() <= 1e-4, rule
