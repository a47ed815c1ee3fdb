"""Numerical stability: extreme optical depths, step counts, world scales, grazing rays,
degenerate grids and transfer functions, all against float64 closed forms."""
import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.validation.references import emission_absorption
from dvr_mi.validation.rays import render_rays


def cube_scene(sigma, albedo=0.8, bg=0.5, scale=1.0, step=None, medium=None, **integ):
    d = {"type": "dvr", "jitter": False, "termination": 1.0, **integ}
    if step is not None:
        d["step_size"] = step
    return mi.load_dict({"type": "scene", "integrator": d, "env": {"type": "constant", "radiance": bg},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "to_world": mi.ScalarTransform4f().scale(scale),
                                  "interior": medium or {"type": "homogeneous", "sigma_t": float(sigma), "albedo": albedo}}})


def through_cube(scale=1.0, n=8, seed=0):
    rng = np.random.default_rng(seed)
    o = np.stack([rng.uniform(-0.9, 0.9, n), rng.uniform(-0.9, 0.9, n), np.full(n, 4.0)], 1) * scale
    return o, np.tile([0, 0, -1.0], (n, 1))


@pytest.mark.parametrize("tau_step", [1e-9, 1e-6, 1e-3, 1.0, 1e2, 1e4])
def test_optical_depth_per_step(tau_step):
    """sigma dx from 1e-9 to 1e4 (total 2 sigma from 2e-7 to 2e5 with 100 steps)."""
    dx = 0.02
    sigma = tau_step / dx
    L = render_rays(cube_scene(sigma, step=dx), *through_cube())[:, 0]
    ref = emission_absorption(0.8, sigma * 2.0, 0.5)
    assert np.all(np.isfinite(L))
    # the emitted part c (1 - T) is what cancels for tiny depths: check it separately
    assert np.max(np.abs(L - ref) / ref) < 1e-5
    emitted = L - 0.5 * np.exp(-2 * sigma)
    assert np.max(np.abs(emitted / (0.8 * -np.expm1(-2 * sigma)) - 1)) < 2e-3 or tau_step < 1e-6


def test_a_million_steps_on_one_ray():
    """1e6 steps of 2e-6 across the cube with a total optical depth of 1e-3: the summed depth
    keeps T exact where a product of (1 - alpha) would stall at 1 (each factor rounds to 1)."""
    sigma, dx = 5e-4, 2e-6
    scene = cube_scene(sigma, albedo=0.0, bg=1.0, step=dx, max_steps=2_000_000)
    L = render_rays(scene, [[0.1, 0.2, 4.0]], [[0, 0, -1.0]])[0, 0]
    assert L == pytest.approx(np.exp(-sigma * 2.0), rel=1e-6)
    assert np.float32(1.0) - np.float32(-np.expm1(-sigma * dx)) == np.float32(1.0)   # why a product fails


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
@pytest.mark.parametrize("sigma,bg", [(0.7, 0.0), (0.7, 0.5), (7.0, 0.0), (7.0, 0.5)])
@pytest.mark.parametrize("n", [1e5, 1e6, 1e7])
def test_emitted_colour_at_any_step_count(n, sigma, bg, compositing):
    """n steps across the cube (chord 2), colour (0.9, 0.5, 0.1), with and without a
    background: relative error <= 1e-5 in every channel. Uncompensated, the colour sum lost
    9-11 % at 1e7 steps (sigma 0.7) and 1.8 % (sigma 7): late terms fell below its rounding unit."""
    colour = [0.9, 0.5, 0.1]
    medium = {"type": "homogeneous", "sigma_t": sigma, "albedo": {"type": "rgb", "value": colour}}
    scene = cube_scene(0, bg=bg, step=2.0 / n, medium=medium, compositing=compositing, max_steps=1 << 25)
    L = render_rays(scene, [[0.1, 0.2, 4.0], [-0.3, 0.5, 4.0]], [[0, 0, -1.0]] * 2)
    ref = emission_absorption(np.array(colour), 2.0 * sigma, bg)
    assert np.abs(L / ref - 1).max() <= 1e-5


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e3, 1e6])
def test_world_scale_invariance(scale):
    """The whole scene scaled by s (sigma by 1/s, step by s): the same image. Mitsuba's own
    ray offsets break below 1e-3; dvr's boundary offsets are relative."""
    sigma = 1.3 / scale
    o, d = through_cube(scale)
    L = render_rays(cube_scene(sigma, scale=scale, step=0.01 * scale), o, d)[:, 0]
    ref = emission_absorption(0.8, 1.3 * 2.0, 0.5)
    assert np.max(np.abs(L / ref - 1)) < 1e-4


def test_grazing_axis_parallel_and_corner_rays_stay_bounded():
    """Rays along faces and edges, through corners and parallel to axes: finite, and between
    the empty and the full-chord answers."""
    sigma = 2.0
    scene = cube_scene(sigma)
    o = np.array([[0.0, 1.0, 4.0], [1.0, 1.0, 4.0], [-1.0, 0.3, 4.0], [4.0, 4.0, 4.0], [0.999999, 0.5, 4.0],
                  [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    d = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, -1.0], [-1, -1, -1.0], [0, 0, -1.0], [-1, 0, 0], [0, -1, 0]])
    L = render_rays(scene, o, d)[:, 0]
    full = emission_absorption(0.8, sigma * 2 * np.sqrt(3), 0.5)
    assert np.all(np.isfinite(L))
    lo, hi = min(0.5, full), max(0.5, full, 0.8)
    assert np.all((L >= lo - 1e-6) & (L <= hi + 1e-6))
    assert L[3] == pytest.approx(full, rel=1e-4)                 # the main diagonal, corner to corner
    assert L[4] == pytest.approx(emission_absorption(0.8, 4.0, 0.5), rel=1e-4)
    np.testing.assert_allclose(L[5:], emission_absorption(0.8, 4.0, 0.5), rtol=1e-4)


def test_camera_on_the_boundary():
    """A ray starting exactly on the cube's face, pointing in: the whole chord counts."""
    L = render_rays(cube_scene(1.0), [[0.2, 0.3, 1.0]], [[0, 0, -1.0]])[0, 0]
    assert L == pytest.approx(emission_absorption(0.8, 2.0, 0.5), rel=1e-4)


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 5, 5), (2, 2, 2), (3, 1, 7)])
def test_degenerate_grids(shape):
    """1x1x1, 1xNxN, 2x2x2 and flat grids of constant data: the constant closed form."""
    grid = {"type": "gridvolume", "data": mi.TensorXf(np.full(shape + (1,), 0.5, np.float32)),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}
    med = {"type": "tfmedium", "data": grid, "transfer_function": "0 0 0 0 0; 0.5 0.8 0.8 0.8 1.5; 1 0 0 0 0"}
    L = render_rays(cube_scene(0, medium=med), *through_cube())[:, 0]
    assert np.max(np.abs(L / emission_absorption(0.8, 3.0, 0.5) - 1)) < 1e-4


def test_huge_value_ranges_and_flat_transfer_functions():
    data = np.array([[[0.0, 1e30]]], np.float32).repeat(2, 0).repeat(2, 1)
    grid = {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}
    for tf in ("0 0.5 0.5 0.5 1; 1e30 0.5 0.5 0.5 1", "5 0.5 0.5 0.5 1", "0 1 1 1 0; 1e30 1 1 1 0"):
        med = {"type": "tfmedium", "data": grid, "transfer_function": tf}
        L = render_rays(cube_scene(0, medium=med), *through_cube())[:, 0]
        sigma = 0.0 if tf.endswith(" 0") else 1.0
        c = 1.0 if sigma == 0 else 0.5
        assert np.max(np.abs(L / emission_absorption(c, 2.0 * sigma, 0.5) - 1)) < 1e-4


def test_camera_inside_a_volume_without_a_sensor_medium():
    """The medium of each segment comes from the boundary at its end, so a camera inside the
    cube needs no sensor medium (Mitsuba's volpath would treat the first segment as vacuum)."""
    L = render_rays(cube_scene(1.3, albedo=0.6), [[0.0, 0.0, 0.0]], [[1.0, 0.2, 0.1]])[0, 0]
    D = np.linalg.norm([1, 0.2, 0.1])
    assert L == pytest.approx(emission_absorption(0.6, 1.3 * D, 0.5), rel=1e-4)


@pytest.mark.parametrize("termination", [0.5, 0.9, 0.999, 1.0])
def test_termination_bias_bound_on_heterogeneous_data(termination):
    """|L(termination) - L(1)| <= (1 - termination) x the largest radiance behind (here the
    background 2 and emission <= 1)."""
    med = {"type": "tfmedium", "filename": "marschner-lobb:24",
           "transfer_function": "0 0 0 0 0; 0.5 1 0.6 0.2 12; 1 0.2 0.2 0.2 2"}
    o, d = through_cube(n=64, seed=3)
    exact = render_rays(cube_scene(0, medium=med, bg=2.0, step=0.01), o, d)
    L = render_rays(cube_scene(0, medium=med, bg=2.0, step=0.01, termination=termination), o, d)
    assert np.all(np.abs(L - exact) <= (1 - termination) * 2.0 + 1e-6)
