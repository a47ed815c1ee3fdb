"""Gradients of dvr images (the replay adjoint, ``compositing.over_adjoint``): directional
derivatives of the image mean against central finite differences, forward mode against reverse
mode, for every differentiable parameter kind.

The check follows Mitsuba's own AD tests: one random direction v over a parameter's entries,
the derivative of L(theta + eps v) by reverse mode (g . v), forward mode (``render_forward``) and
central differences at eps 1e-3 of the parameter's scale and at half that (the change between the
two measures the differences' own error: :func:`check`); relative error <= 1e-2 plus twice that
change against the differences, <= 1e-4 between the two modes. Jitter off unless stated (with jitter the
differences are taken at the gradient pass's seed)."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.rules.compositing import over, over_adjoint
from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.validation.scenes import sensor

TF = "0 0.2 0.4 0.9 0.2; 0.5 0.9 0.5 0.1 3; 1 0.3 0.3 0.3 1"
SEED, SEED_GRAD = 0, 1


def grid(n=12, to_world=None):
    return {"type": "gridvolume", "data": mi.TensorXf(marschner_lobb_grid(n).astype(np.float32)[..., None]),
            "to_world": to_world or mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}


def media(kind):
    if kind == "tfmedium":
        return {"type": "tfmedium", "data": grid(), "transfer_function": TF, "scale": 1.5}
    if kind == "heterogeneous":
        return {"type": "heterogeneous", "sigma_t": grid(), "albedo": 0.7, "scale": 2.0}
    return {"type": "homogeneous", "sigma_t": 0.8, "albedo": {"type": "rgb", "value": [0.9, 0.5, 0.2]}}


def make_scene(kind="tfmedium", res=8, lights=None, medium=None, **integ):
    d = {"type": "scene",
         "integrator": {"type": "dvr", "jitter": False, "termination": 1.0, "step_size": 0.05, **integ},
         "sensor": sensor("perspective_oblique", res, 1), "env": {"type": "constant", "radiance": 0.3},
         "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium or media(kind)}}
    d.update(lights or {})
    return mi.load_dict(d)


def image_mean(scene, seed):
    return float(np.array(mi.render(scene, seed=seed), np.float64).mean())


def directional(scene, key, v, eps):
    """(reverse g.v, forward, central difference, sum |g_i v_i|) of the image mean along v for
    params[key]. The last is the scale of float32 accumulation errors in g.v (a sum of terms of
    both signs)."""
    params = mi.traverse(scene)
    base = type(params[key])(params[key])
    V = type(base)(np.asarray(v, np.float32).reshape(np.array(base).shape))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=SEED, seed_grad=SEED_GRAD)
    dr.backward(dr.mean(img, axis=None))
    terms = np.array(dr.grad(params[key]), np.float64) * np.array(V, np.float64)
    reverse, magnitude = float(np.sum(terms)), float(np.sum(np.abs(terms)))
    dr.disable_grad(params[key])
    params[key] = type(base)(base)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], V)
    # tangents through what update() derived from the parameter (a transfer function's table)
    # are propagated before the render, which isolates its own AD graph
    dr.enqueue(dr.ADMode.Forward, params[key])
    dr.traverse(dr.ADMode.Forward, dr.ADFlag.ClearEdges)
    fwd_img = scene.integrator().render_forward(scene, params, seed=SEED_GRAD)
    forward = float(np.array(fwd_img, np.float64).mean())
    dr.disable_grad(params[key])
    fd = []
    for step in (eps, eps / 2):
        out = []
        for s in (1, -1):
            params[key] = base + s * step * V
            params.update()
            out.append(image_mean(scene, SEED_GRAD))
        fd.append((out[0] - out[1]) / (2 * step))
    params[key] = type(base)(base)
    params.update()
    return reverse, forward, tuple(fd), magnitude


def random_direction(shape, seed=3, mask=None):
    v = np.random.default_rng(seed).uniform(-1, 1, shape)
    return v if mask is None else np.where(mask, v, 0.0)


def check(rev, fwd, fd, magnitude, tol=1e-2, modes_agree=1e-4):
    """Reverse and forward mode each against the central differences ``fd`` = (at eps, at
    eps / 2), and against each other. The differences' own error is measured, not assumed:
    halving eps changes a central difference by about 3/4 of its O(eps^2) error where the image
    is smooth in the parameter, and by about its whole error where it is not (a sample's value
    crossing a transfer-function control point is a kink; float32 round-off of the image mean,
    divided by eps, is noise of either sign). So the finer difference is off by at most
    |fd(eps) - fd(eps/2)| + its round-off, and the bound is tol |fd| plus twice that change. A
    wrong adjoint (22 % off for the replay's ordering mistake) fails it: on these scenes the
    change is below 1 %. The two modes agree to ``modes_agree`` of the sum of the terms'
    magnitudes (float32 accumulation of terms of both signs); None where they need not (see the
    spectral test)."""
    fd_eps, fd_half = fd
    assert abs(fd_half) > 1e-7, "the derivative under test must not vanish"
    spread = abs(fd_eps - fd_half)
    assert spread <= 0.05 * abs(fd_half), ("finite differences do not converge", fd)
    for mode in (rev, fwd):
        assert abs(mode - fd_half) <= tol * abs(fd_half) + 2 * spread, (rev, fwd, fd)
    if modes_agree is not None:
        assert abs(fwd - rev) <= modes_agree * max(abs(rev), magnitude), (rev, fwd, magnitude)


def interior_values_mask(values, eps):
    """Control-point entries a +-eps step keeps valid (colours in [0, 1], extinction >= 0)."""
    v = np.array(values, np.float64)
    ok = (v > 2 * eps) & (v < 1 - 2 * eps)
    ok[:, 3] = v[:, 3] > 2 * eps
    return ok


PARAMETERS = {
    # kind, key suffix, eps
    "tfmedium data": ("tfmedium", "interior_medium.data.data", 1e-3),
    "tfmedium transfer function values": ("tfmedium", "interior_medium.transfer_function.values", 1e-3),
    "tfmedium scale": ("tfmedium", "interior_medium.scale", 1e-3),
    "heterogeneous sigma_t grid": ("heterogeneous", "interior_medium.sigma_t.data", 1e-3),
    "heterogeneous albedo": ("heterogeneous", "interior_medium.albedo.value.value", 1e-3),
    "homogeneous sigma_t": ("homogeneous", "interior_medium.sigma_t.value.value", 1e-3),
    "homogeneous albedo": ("homogeneous", "interior_medium.albedo.value.value", 1e-3),
    "environment radiance": ("tfmedium", "env.radiance.value", 1e-3),
}


#: The rules whose adjoint replays the parts of each step (their own tests below).
REPLAYED = {"split": dict(quadrature="split", tolerance=1e-6), "preintegrated": dict(quadrature="preintegrated")}


@pytest.mark.parametrize("quadrature", ["riemann", "preintegrated"])
@pytest.mark.parametrize("name", PARAMETERS)
def test_directional_derivative_against_finite_differences(name, quadrature):
    """Every parameter kind, with the Riemann sum and with ``preintegrated`` (its adjoint
    replays each step's exact integral panel by panel, its knot crossings detached, against a
    primal whose full steps read the table)."""
    kind, suffix, eps = PARAMETERS[name]
    scene = make_scene(kind, quadrature=quadrature)
    key = "cube." + suffix if suffix.startswith("interior") else suffix
    value = np.array(mi.traverse(scene)[key])
    mask = interior_values_mask(value, eps) if suffix.endswith("values") else None
    check(*directional(scene, key, random_direction(value.shape, mask=mask), eps))


@pytest.mark.parametrize("variant", ["llvm_ad_mono", "llvm_ad_spectral"])
def test_gradients_in_mono_and_spectral(variant):
    """In spectral variants both modes are checked against the differences, not against each
    other: the colour is an sRGB-model polynomial in the wavelength whose coefficients are large
    for saturated colours, and its float32 derivative depends on the order of evaluation
    (measured on this scene: forward and reverse 0.08-0.26 % apart, 1e-4 of the terms'
    magnitudes, with this transfer function; 4e-6 to 3e-4 % with a grey or white one)."""
    mi.set_variant(variant)
    scene = make_scene("tfmedium")
    key = "cube.interior_medium.data.data"
    check(*directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3),
          modes_agree=None if variant == "llvm_ad_spectral" else 1e-4)


@pytest.mark.parametrize("quadrature", ["riemann", "preintegrated"])
@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
@pytest.mark.parametrize("settings", [{}, {"termination": 0.95}, {"empty_space_skipping": False}],
                         ids=["default", "early termination", "no skipping"])
def test_compositing_orders_termination_and_skipping(quadrature, compositing, settings):
    """Both orders give one gradient; with early termination it is the gradient of what was
    rendered; skipping in the primal pass changes nothing. The termination threshold is one that
    no ray's depth crosses within the differences' steps, where a ray's last step comes or goes
    and the difference measures that jump (on this scene: 0.9 for ``riemann``, 0.95 for
    ``preintegrated``; the check's convergence test catches it)."""
    if quadrature == "preintegrated" and "termination" in settings:
        settings = {"termination": 0.97}
    scene = make_scene("tfmedium", compositing=compositing, quadrature=quadrature, **settings)
    key = "cube.interior_medium.data.data"
    check(*directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3))


@pytest.mark.parametrize("quadrature", ["riemann", "preintegrated"])
def test_jitter_on_with_the_gradient_seed(quadrature):
    """With jitter (``preintegrated``: the first step of each segment clipped, integrated
    exactly), the differences taken at the gradient pass's seed."""
    scene = make_scene("tfmedium", jitter=True, res=6, quadrature=quadrature)
    key = "cube.interior_medium.data.data"
    check(*directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3))


@pytest.mark.parametrize("gradient", ["on_the_fly", "precomputed"])
def test_phong_gradients(gradient):
    lights = {"sun": {"type": "directional", "direction": [-1, -0.5, -1], "irradiance": 2.0}}
    scene = make_scene("tfmedium", shading="phong", gradient=gradient, lights=lights)
    key = "cube.interior_medium.data.data"
    check(*directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3))


@pytest.mark.parametrize("quadrature", ["riemann", "preintegrated", "split"])
def test_zero_extinction_control_point_has_its_gradient_with_skipping(quadrature):
    """A control point at zero extinction: skipping leaves the samples it reaches out of the
    primal (their extinction is 0; ``split`` also skips the cells and pieces without
    extinction), but they have a derivative; forward differences (the extinction cannot go
    below 0)."""
    tf = "0 0.5 0.5 0.5 0; 0.3 0.5 0.5 0.5 0; 0.5 0.9 0.5 0.1 3; 1 0.3 0.3 0.3 1"
    medium = {"type": "tfmedium", "data": grid(), "transfer_function": tf}
    scene = make_scene(medium=medium, empty_space_skipping=True, quadrature=quadrature)
    key = "cube.interior_medium.transfer_function.values"
    params = mi.traverse(scene)
    v = np.zeros((4, 4))
    v[1, 3] = 1.0                                        # the extinction at x = 0.3, now 0
    V = mi.TensorXf(v.astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=SEED, seed_grad=SEED_GRAD)
    dr.backward(dr.mean(img, axis=None))
    reverse = float(np.sum(np.array(dr.grad(params[key])) * v))
    dr.disable_grad(params[key])
    base = mi.TensorXf(params[key])
    eps = 1e-3
    f0 = image_mean(scene, SEED_GRAD)
    params[key] = base + eps * V
    params.update()
    fd = (image_mean(scene, SEED_GRAD) - f0) / eps
    assert abs(fd) > 1e-5 and abs(reverse - fd) <= 2e-2 * abs(fd), (reverse, fd)


def test_the_wrong_replay_order_is_caught(monkeypatch):
    """Forming a step's contribution from L before peeling the step's own emission (the known
    ordering mistake) fails the finite-difference check."""
    import dvr_mi.render.marches
    from dvr_mi.rules.compositing import alpha_from_optical_depth, compensated, kahan_add

    def wrong_order(L, L_comp, T, tau, tau_comp, tau_k, c):
        Le = T * alpha_from_optical_depth(tau_k) * c
        tau_k0 = dr.detach(tau_k)
        Lo = Le - compensated(L, L_comp) * (tau_k - tau_k0)
        tau_next, tau_comp_next = kahan_add(tau, tau_comp, tau_k0)
        L_next, L_comp_next = kahan_add(L, L_comp, type(L)(-dr.detach(Le)))
        return L_next, L_comp_next, tau_next, tau_comp_next, dr.exp(-tau_next), Lo
    monkeypatch.setattr(dvr_mi.render.marches, "over_adjoint", wrong_order)
    scene = make_scene("tfmedium")
    key = "cube.interior_medium.data.data"
    rev, fwd, fd, magnitude = directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3)
    assert abs(rev - fd[1]) > 0.05 * abs(fd[1])
    with pytest.raises(AssertionError):
        check(rev, fwd, fd, magnitude)


@pytest.mark.parametrize("rule", REPLAYED)
def test_replayed_rules_in_mono_and_refused_with_phong(rule):
    """Mono: the parts' colour is its luminance in the replay as in the primal. Phong and
    gradient opacity: the replay differentiates the emission of each part of a step, not the
    step's shading, so they are refused by name."""
    mi.set_variant("llvm_ad_mono")
    scene = make_scene("tfmedium", quadrature=rule)
    key = "cube.interior_medium.data.data"
    check(*directional(scene, key, random_direction(np.array(mi.traverse(scene)[key]).shape), 1e-3))
    mi.set_variant("llvm_ad_rgb")
    lights = {"sun": {"type": "directional", "direction": [-1, -0.5, -1], "irradiance": 2.0}}
    from conftest import error_text
    for kw, got in [(dict(shading="phong", lights=lights), "got 'phong' (its"),
                    (dict(gradient_opacity="0 0; 1 1"), "got 'emission' with gradient opacity (its")]:
        lit = kw.pop("lights", None)
        scene = make_scene("tfmedium", quadrature=rule, lights=lit, **kw)
        params = mi.traverse(scene)
        dr.enable_grad(params["cube.interior_medium.scale"])
        params.update()
        with pytest.raises(Exception) as e:
            dr.backward(dr.mean(mi.render(scene, params, seed=SEED, seed_grad=SEED_GRAD), axis=None))
        assert (f"quadrature '{rule}' is differentiable with shading 'emission' and no gradient opacity only, "
                + got) in error_text(e.value)


def test_single_scatter_is_refused_with_a_clear_error():
    scene = make_scene("tfmedium", shading="single_scatter",
                       lights={"sun": {"type": "directional", "direction": [0, 0, -1]}})
    params = mi.traverse(scene)
    key = "cube.interior_medium.scale"
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as e:
        img = mi.render(scene, params, seed=SEED, seed_grad=SEED_GRAD)
        dr.backward(dr.mean(img, axis=None))
    from conftest import error_text
    assert "single_scatter' is not differentiable" in error_text(e.value)


def test_over_adjoint_worked_numbers():
    """Two steps of alpha 0.5, colour 1, no background: L = 0.75, dL/dtau_1 = 0.25, dL/dtau_2 =
    0.25 (= T_2 alpha_2' = 0.5 x 0.5), the same as differentiating over() forward."""
    ln2 = float(np.log(2.0))
    taus = [mi.Float(ln2), mi.Float(ln2)]
    for t in taus:
        dr.enable_grad(t)
    zero = mi.Float(0.0)
    L, Lc, tau, tc, T = mi.Float(0.75), zero, zero, zero, mi.Float(1.0)
    grads = []
    for t in taus:
        L, Lc, tau, tc, T, Lo = over_adjoint(L, Lc, T, tau, tc, t, mi.Float(1.0))
        dr.backward(Lo)
    grads = [dr.grad(t)[0] for t in taus]
    assert grads == pytest.approx([0.25, 0.25], rel=1e-6)
    assert L[0] == pytest.approx(0.0, abs=1e-7)                 # everything peeled
    # the same by differentiating the primal over() directly
    t1, t2 = mi.Float(ln2), mi.Float(ln2)
    dr.enable_grad(t1, t2)
    C, Cc, tau, tc, T = over(zero, zero, mi.Float(1.0), zero, zero, t1, mi.Float(1.0))
    C, Cc, tau, tc, T = over(C, Cc, T, tau, tc, t2, mi.Float(1.0))
    dr.backward(C - Cc)
    assert [dr.grad(t1)[0], dr.grad(t2)[0]] == pytest.approx([0.25, 0.25], rel=1e-5)


@pytest.mark.parametrize("value,message", [
    (np.zeros((2, 4)), "must have shape (3, 4)"),
    (np.array([[0.2, 0.4, 0.9, 0.2], [0.9, 1.5, 0.1, 3], [0.3, 0.3, 0.3, 1]]), "colour values must be linear RGB in [0, 1]"),
    (np.array([[0.2, 0.4, 0.9, 0.2], [0.9, 0.5, 0.1, -3], [0.3, 0.3, 0.3, 1]]), "extinction (opacity) must be finite and >= 0"),
])
def test_bad_transfer_function_values_are_refused(value, message):
    scene = make_scene("tfmedium")
    params = mi.traverse(scene)
    params["cube.interior_medium.transfer_function.values"] = mi.TensorXf(value.astype(np.float32))
    with pytest.raises(Exception) as e:
        params.update()
    from conftest import error_text
    text = error_text(e.value)
    assert "parameter 'transfer_function.values'" in text and message in text, text


def test_bad_scale_is_refused():
    scene = make_scene("tfmedium")
    params = mi.traverse(scene)
    params["cube.interior_medium.scale"] = -1.0
    with pytest.raises(Exception) as e:
        params.update()
    from conftest import error_text
    assert "parameter 'scale' must be one finite value >= 0" in error_text(e.value)


@pytest.mark.parametrize("name", ["tfmedium data", "tfmedium transfer function values", "tfmedium scale",
                                  "heterogeneous sigma_t grid"])
def test_split_gradients_against_finite_differences(name):
    """The split rule's replay (each piece's emission and depth attached, its crossings
    detached): within 1e-2 of central differences, forward = reverse to 1e-4, for the data grid,
    the transfer-function values and the scale, and a heterogeneous medium's grid."""
    kind, suffix, eps = PARAMETERS[name]
    scene = make_scene(kind, **REPLAYED["split"])
    key = "cube." + suffix
    value = np.array(mi.traverse(scene)[key])
    mask = interior_values_mask(value, eps) if suffix.endswith("values") else None
    check(*directional(scene, key, random_direction(value.shape, mask=mask), eps))


@pytest.mark.parametrize("quadrature", ["riemann", "split"])
def test_gradients_through_a_clipping_plane(quadrature):
    """A composite cut by an oblique plane (the segments cut exactly, the same in the adjoint
    pass): both modes against central differences, for the data and the transfer function."""
    scene = make_scene("tfmedium", quadrature=quadrature, clip_planes="0 0 0.2 0.3 0.2 -1",
                       **({"tolerance": 1e-6} if quadrature == "split" else {}))
    for key in ("cube.interior_medium.data.data", "cube.interior_medium.transfer_function.values"):
        value = np.array(mi.traverse(scene)[key])
        mask = interior_values_mask(value, 1e-3) if key.endswith("values") else None
        check(*directional(scene, key, random_direction(value.shape, mask=mask), 1e-3))


@pytest.mark.parametrize("quadrature", ["riemann", "split"])
@pytest.mark.parametrize("blend, window", [("maximum", None), ("minimum", None), ("maximum", "0.1 0.8"), ("minimum", "0.0 0.6")])
def test_gradients_of_a_projection(quadrature, blend, window):
    """A maximum (minimum) is the transfer function's colour (the window's grey) of the data at
    the point that attains it: its derivative is the data's there (the extreme's point moves, but
    the value's first-order change is the data's at a fixed point). Both modes against central
    differences, for the data and the transfer function's values (no window). On random data:
    the Marschner-Lobb signal's symmetry makes some rays' extremes ties of two points, where the
    extreme has no derivative (one pixel of split's minimum measured 1 % off)."""
    data = np.random.default_rng(4).random((12, 12, 12)).astype(np.float32)
    medium = {"type": "tfmedium", "transfer_function": TF, "scale": 1.5,
              "data": {**grid(), "data": mi.TensorXf(data[..., None])}}
    scene = make_scene(medium=medium, quadrature=quadrature, blend=blend, **({"window": window} if window else {}))
    keys = ["cube.interior_medium.data.data"] + ([] if window else ["cube.interior_medium.transfer_function.values"])
    for key in keys:
        value = np.array(mi.traverse(scene)[key])
        mask = interior_values_mask(value, 1e-3) if key.endswith("values") else None
        # the minimum through the transfer function: forward and reverse measured 0.13-0.2 % apart
        # (each within 1 % of the differences; through a window they agree): checked each against
        # the differences only
        apart = blend == "minimum" and window is None and key.endswith("data.data")
        check(*directional(scene, key, random_direction(value.shape, mask=mask), 1e-3),
              modes_agree=None if apart else 1e-4)
