"""Property-based tests (hypothesis) over random small volumes, transfer functions and rays."""
import numpy as np
import pytest
import mitsuba as mi
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import float32_rtol
from dvr_mi.validation.rays import render_rays

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))


@st.composite
def cases(draw):
    shape = tuple(draw(st.integers(1, 5)) for _ in range(3))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    data = rng.random(shape).astype(np.float32)
    n_pts = draw(st.integers(1, 4))
    xs = np.sort(rng.random(n_pts))
    rows = [f"{x:.4f} {rng.random():.3f} {rng.random():.3f} {rng.random():.3f} {rng.uniform(0, 8):.3f}" for x in xs]
    n_rays = 16
    o = np.stack([rng.uniform(-1.2, 1.2, n_rays), rng.uniform(-1.2, 1.2, n_rays), np.full(n_rays, 4.0)], 1)
    d = np.stack([rng.normal(0, 0.2, n_rays), rng.normal(0, 0.2, n_rays), -np.ones(n_rays)], 1)
    return data, "; ".join(rows), o, d, draw(st.sampled_from([0.01, 0.05, 0.2]))


def scene(data, tf, step, scale=1.0, density=1.0, black=False, **integ):
    if black:
        tf = "; ".join(" ".join([r.split()[0], "0", "0", "0", r.split()[4]]) for r in tf.split("; "))
    grid = {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
            "to_world": mi.ScalarTransform4f().scale(scale) @ mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}
    return mi.load_dict({"type": "scene",
                         "integrator": {"type": "dvr", "step_size": step * scale, "termination": 1.0, "jitter": False, **integ},
                         "env": {"type": "constant", "radiance": 1.0},
                         "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale(scale),
                                  "interior": {"type": "tfmedium", "data": grid, "transfer_function": tf,
                                               "scale": density / scale}}})


@SETTINGS
@given(cases())
def test_transmittance_in_unit_interval_and_finite(case):
    data, tf, o, d, step = case
    T = render_rays(scene(data, tf, step, black=True), o, d)
    assert np.all(np.isfinite(T)) and np.all((T >= 0) & (T <= 1 + 1e-6))


@SETTINGS
@given(cases())
def test_front_to_back_equals_back_to_front_and_skipping_is_exact(case):
    data, tf, o, d, step = case
    ftb = render_rays(scene(data, tf, step), o, d)
    btf = render_rays(scene(data, tf, step, compositing="back_to_front"), o, d)
    noskip = render_rays(scene(data, tf, step, empty_space_skipping=False), o, d)
    assert np.all(np.isfinite(ftb))
    # the same samples composited in the other order (the radiances are at most 1 here: a
    # colour <= 1 emitted, a background of 1): the float32 bound of the ray's samples, the
    # longest chord of the [-1, 1]^3 box in steps
    samples = int(np.ceil(2 * np.sqrt(3) / step)) + 1
    assert np.abs(ftb - btf).max() <= float32_rtol(samples)
    assert np.abs(ftb - noskip).max() <= float32_rtol(samples)      # skipped samples add exact zeros


@SETTINGS
@given(cases())
def test_transmittance_decreases_with_density(case):
    data, tf, o, d, step = case
    T1 = render_rays(scene(data, tf, step, density=1.0, black=True), o, d)
    T2 = render_rays(scene(data, tf, step, density=2.0, black=True), o, d)
    assert np.all(T2 <= T1 + 1e-6)


@SETTINGS
@given(cases(), st.sampled_from([1e-3, 10.0, 1e4]))
def test_invariant_under_a_uniform_rescaling(case, s):
    data, tf, o, d, step = case
    base = render_rays(scene(data, tf, step), o, d)
    scaled = render_rays(scene(data, tf, step, scale=s), o * s, d)
    assert np.abs(base - scaled).max() <= 2e-4
