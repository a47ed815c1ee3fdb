"""Phong shading: gradient normals against the analytic Marschner-Lobb gradient, the shaded
integral against a float64 evaluation of the Phong formula at the same samples, flat regions."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import constant_grid, perspective, emission_absorption, inside_mask, ortho_cube_scene, stepped_split
from dvr_mi.media.scene_media import SceneMedia
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.reference_integrator import GridField
from dvr_mi.classification.transfer_function import parse_inline
from dvr_mi.validation.scenes import grid_volume
from dvr_mi.validation.studies.normals import angular_errors


@pytest.mark.parametrize("mode", ["precomputed", "on_the_fly"])
def test_normals_converge_to_the_analytic_gradient(mode):
    """Mean angle between the estimated and the exact gradient falls at second order once the
    signal is resolved (central differences of a trilinear field, both modes); the validator's
    normals study plots the same."""
    p = np.random.default_rng(0).uniform(-0.7, 0.7, (20000, 3))
    ns = [64, 96, 128]
    errs = [angular_errors(mode, n, p).mean() for n in ns]
    order = np.polyfit(np.log(2.0 / np.array(ns)), np.log(errs), 1)[0]
    assert errs[-1] < 2.0 and 1.8 <= order <= 2.6, (errs, order)


def test_gradients_in_world_space_on_non_cubic_voxels():
    """A linear field f = 0.3 x - 0.2 y + 0.5 z on a grid stretched to 2 x 4 x 8 world units:
    both modes give the world gradient (0.3, -0.2, 0.5) away from the clamped rim."""
    n = (8, 12, 16)                                    # X, Y, Z voxels
    lo, hi = np.array([-1.0, -2.0, -4.0]), np.array([1.0, 2.0, 4.0])
    cx, cy, cz = [lo[i] + (np.arange(n[i]) + 0.5) * (hi[i] - lo[i]) / n[i] for i in range(3)]
    z, y, x = np.meshgrid(cz, cy, cx, indexing="ij")
    f = 0.3 * x - 0.2 * y + 0.5 * z
    vol = {"type": "gridvolume", "data": mi.TensorXf(f.astype(np.float32)[..., None]),
           "to_world": mi.ScalarTransform4f().translate(lo.tolist()).scale((hi - lo).tolist())}
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"},
                          "interior": {"type": "tfmedium", "data": vol, "transfer_function": "-9 1 1 1 1; 9 1 1 1 1"}}})
    media = SceneMedia(scene)
    p = np.random.default_rng(1).uniform(0.5, 1.0, (200, 3)) * (lo * 0.6) * np.sign(np.random.default_rng(2).uniform(-1, 1, (200, 3)))
    for mode in ("precomputed", "on_the_fly"):
        media.prepare_gradients(mode)
        g, _ = media.gradient(mi.UInt32(0), mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)]), mode, mi.Bool(True))
        g = np.stack([np.array(g[i]) for i in range(3)], 1)
        np.testing.assert_allclose(g, np.tile([0.3, -0.2, 0.5], (200, 1)), atol=1e-4)


# -- the Phong formula in float64 ------------------------------------------------------------
N_GRID, STEP = 24, 0.02
TF = "0 0 0 0 0; 0.25 0.9 0.6 0.3 1; 0.5 0.8 0.8 0.9 6; 1 0.8 0.8 0.9 6"
LIGHT_TO = np.array([1.0, 1.0, 1.0]) / np.sqrt(3)      # direction towards the light
IRRADIANCE, AMBIENT, BG = 1.5, 0.1, 0.1
KA, KD, KS, SHININESS = 0.1, 0.7, 0.2, 10.0


def sphere_field(n=N_GRID):
    c = -1 + (np.arange(n) + 0.5) * 2 / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.clip(1.0 - np.sqrt(x * x + y * y + z * z), 0.0, 1.0)


def central_differences_numpy(f, voxel):
    """The central difference G = (f(x+1) - f(x-1)) / 2 at voxel centres, clamped neighbours, world units."""
    out = []
    for ax in (2, 1, 0):            # x, y, z
        n = f.shape[ax]
        up = np.take(f, np.minimum(np.arange(n) + 1, n - 1), axis=ax)
        dn = np.take(f, np.maximum(np.arange(n) - 1, 0), axis=ax)
        out.append((up - dn) / (2 * voxel))
    return out


def phong_reference(o, d, two_sided=True, step=STEP, lit=True, opacity=None):
    """The Phong formula along the rays in float64 (a left Riemann sum at ``step``): Phong
    (``lit``; else the classified colour) and, with ``opacity`` = (xs, ys), sigma times the
    gradient-opacity function of |grad f|."""
    f = sphere_field()
    lo, hi = (-1,) * 3, (1,) * 3
    field = GridField(f, lo, hi)
    grads = [GridField(g, lo, hi) for g in central_differences_numpy(f, 2.0 / N_GRID)]
    floor = 1e-6 * (f.max() - f.min()) / (2.0 / N_GRID)
    tf = parse_inline(TF)
    L = np.zeros((len(o), 3))
    for r in range(len(o)):
        a, b = 3.0, 5.0            # the rays run along -z from z = 4 through the cube
        t = a + np.arange(int(np.ceil((b - a) / step))) * step
        h = np.minimum(step, b - t)
        p = o[r] + t[:, None] * d[r]
        rgb, sigma = tf.evaluate(field.value(p))
        g = np.stack([gf.value(p) for gf in grads], 1)
        norm = np.linalg.norm(g, axis=1)
        has = norm > floor
        N = -g / np.maximum(norm, 1e-300)[:, None]
        ndl = N @ LIGHT_TO
        n_lit = np.where((ndl < 0)[:, None] & two_sided, -N, N)
        cos = np.abs(ndl) if two_sided else np.maximum(ndl, 0)
        R = 2 * np.sum(n_lit * LIGHT_TO, 1)[:, None] * n_lit - LIGHT_TO
        spec = np.maximum(R @ -d[r], 0) ** SHININESS * (cos > 0)
        direct = np.where(has, IRRADIANCE * (KD * cos + KS * spec), 0.0)
        Le = rgb * (KA * AMBIENT + direct)[:, None] if lit else rgb
        if opacity is not None:
            sigma = sigma * np.interp(norm, *opacity)
        alpha = -np.expm1(-sigma * h)
        T = np.exp(-np.concatenate([[0.0], np.cumsum(sigma * h)]))
        L[r] = np.sum((T[:-1] * alpha)[:, None] * Le, 0) + T[-1] * BG
    return L


@pytest.mark.parametrize("gradient", ["precomputed", "on_the_fly"])
@pytest.mark.parametrize("two_sided", [True, False])
def test_phong_matches_the_seed_formula_in_float64(gradient, two_sided):
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "shading": "phong", "gradient": gradient, "jitter": False,
                       "termination": 1.0, "step_size": STEP, "two_sided": two_sided},
        "env": {"type": "constant", "radiance": BG},
        "sun": {"type": "directional", "direction": (-LIGHT_TO).tolist(), "irradiance": IRRADIANCE},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "data": grid_volume(sphere_field()), "transfer_function": TF}}})
    rng = np.random.default_rng(3)
    o = np.stack([rng.uniform(-0.8, 0.8, 48), rng.uniform(-0.8, 0.8, 48), np.full(48, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (48, 1))
    L = render_rays(scene, o, d)
    ref = phong_reference(o, d, two_sided)
    # on the fly differs from the precomputed central differences only in the clamped rim
    tol = 1e-4 if gradient == "precomputed" else 2e-3
    assert np.max(np.abs(L - ref) / np.maximum(ref, 1e-3)) < tol
    flat = render_rays(scene, o, d, integrator=mi.load_dict({"type": "dvr", "jitter": False, "termination": 1.0,
                                                             "step_size": STEP}))
    assert np.abs(L - flat).max() > 0.05        # shading changes the image


@pytest.mark.parametrize("skipping", [True, False])
def test_phong_reads_value_and_gradient_in_one_texel_bit_for_bit(monkeypatch, tmp_path, skipping):
    """A Phong sample reads its data value and its gradient from one 4-channel texel per corner
    (gx, gy, gz, f): for a volume file (placed by the project's reader) the frame is bit for bit
    the one that reads the value from the volume and the gradient again in the shading, with
    and without empty-space skipping; for a gridvolume placed by its own ``to_world`` (a
    float32 inverse Mitsuba keeps to itself) the sample values agree to float32 rounding. The
    texels' gradient is the field's central differences."""
    np.save(tmp_path / "sphere.npy", sphere_field().astype(np.float32))
    rng = np.random.default_rng(3)
    o = np.stack([rng.uniform(-0.8, 0.8, 256), rng.uniform(-0.8, 0.8, 256), np.full(256, 4.0)], 1)
    d = np.tile([0.1, -0.05, -1.0], (256, 1))
    scenes = {"file": phong_scene(empty_space_skipping=skipping, volume=str(tmp_path / "sphere.npy")),
              "gridvolume": phong_scene(empty_space_skipping=skipping)}
    ours = {k: render_rays(sc, o, d) for k, sc in scenes.items()}
    prepare = SceneMedia.prepare_gradients

    def separately(self, mode):
        prepare(self, mode)
        for a in self.adapters:
            a.texels = None
    monkeypatch.setattr(SceneMedia, "prepare_gradients", separately)
    theirs = {k: render_rays(sc, o, d) for k, sc in scenes.items()}
    assert np.array_equal(ours["file"], theirs["file"]) and ours["file"].std() > 0.01
    assert np.abs(ours["gridvolume"] - theirs["gridvolume"]).max() < 1e-6
    monkeypatch.undo()
    media = SceneMedia(scenes["file"])
    media.prepare_gradients("precomputed")
    adapter = media.adapters[0]
    p = mi.Point3f(*[mi.Float(v) for v in rng.uniform(-1.0, 1.0, (3, 500))])
    g, s = adapter.texels.eval_with_value(p)
    assert np.array_equal(np.array(s), np.array(adapter.medium.eval_data(p)))
    g_ref = media.gradient(mi.UInt32(0), p, "on_the_fly", mi.Bool(True))[0]
    inner = np.all(np.abs(np.array(p)) < 0.8, axis=0)             # on-the-fly differs in the clamped rim
    assert np.allclose(np.array(g)[:, inner], np.array(g_ref)[:, inner], rtol=0.05, atol=0.05)


def phong_scene(volume=None, **kw):
    """The sphere field's Phong scene (``volume``: a file of it instead of a gridvolume)."""
    data = {"data": grid_volume(sphere_field())} if volume is None else {"filename": volume}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "jitter": False, "termination": 1.0, **{"shading": "phong", **kw}},
        "env": {"type": "constant", "radiance": BG},
        "sun": {"type": "directional", "direction": (-LIGHT_TO).tolist(), "irradiance": IRRADIANCE},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", **data, "transfer_function": TF}}})


def test_split_shades_phong_at_its_quadrature_nodes():
    """``split`` with Phong applies the lighting at its emission's quadrature nodes: it matches
    the Phong formula integrated in float64 at a vanishing step (Richardson on steps of 1/32
    and 1/64 of 0.02: the Riemann sum is first order; the correction is 2.3e-5 at most) to
    2e-4 at tolerances 1e-2 and 1e-4 (measured 8.7e-5 at both: the float32 gradients' share,
    which the Riemann test above allows too), where Phong at each one-voxel step's midpoint
    (the stepped walk) is off by 1.3e-2."""
    rng = np.random.default_rng(4)
    o = np.stack([rng.uniform(-0.8, 0.8, 48), rng.uniform(-0.8, 0.8, 48), np.full(48, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (48, 1))
    fine, finer = phong_reference(o, d, step=STEP / 32), phong_reference(o, d, step=STEP / 64)
    ref = 2 * finer - fine

    def error(**kw):
        return float(np.max(np.abs(render_rays(phong_scene(quadrature="split", **kw), o, d) - ref) / np.maximum(ref, 1e-3)))
    print("Richardson's correction", np.max(np.abs(finer - ref) / np.maximum(ref, 1e-3)))
    for tol in (1e-2, 1e-4):
        err = error(tolerance=tol)
        print(f"split phong at {tol:g}:", err)
        assert err < 2e-4
    got = render_rays(phong_scene(), o, d, integrator=stepped_split(shading="phong", tolerance=1e-4))
    midpoint = float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-3)))
    print("split phong, one-voxel steps shaded at their midpoints:", midpoint)
    assert midpoint > 1e-2


@pytest.mark.parametrize("shading", ["emission", "phong"])
def test_split_applies_gradient_opacity_at_its_quadrature_nodes(shading):
    """With gradient opacity ``split`` sums the optical depth too (sigma G at the quadrature
    nodes, an estimate), still walking segments whole: against the Phong formula integrated in
    float64 at a vanishing step (Richardson, as above; its correction 2.8e-5 at most) to 2e-4
    at tolerance 1e-4 (measured 4.9e-6 with emission, 5.5e-6 with Phong)."""
    opacity = ([0.0, 0.8, 1.6], [0.0, 1.0, 0.3])
    text = "; ".join(f"{x} {y}" for x, y in zip(*opacity))
    rng = np.random.default_rng(6)
    o = np.stack([rng.uniform(-0.8, 0.8, 48), rng.uniform(-0.8, 0.8, 48), np.full(48, 4.0)], 1)
    d = np.tile([0, 0, -1.0], (48, 1))
    lit = shading == "phong"
    fine = phong_reference(o, d, step=STEP / 32, lit=lit, opacity=opacity)
    ref = 2 * phong_reference(o, d, step=STEP / 64, lit=lit, opacity=opacity) - fine
    got = render_rays(phong_scene(quadrature="split", tolerance=1e-4, shading=shading, gradient_opacity=text), o, d)
    err = float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-3)))
    print(f"split, gradient opacity, {shading}:", err, "Richardson's correction", np.max(np.abs(fine - ref) / np.maximum(ref, 1e-3)))
    assert err < 2e-4
    plain = render_rays(phong_scene(quadrature="split", tolerance=1e-4, shading=shading), o, d)
    assert np.abs(plain - got).max() > 1e-2                     # the opacity changes the image


def test_flat_field_falls_back_to_ambient_only():
    """Constant data: no gradient, so each sample is C I_a k_a (no NaN)."""
    integ = {"type": "dvr", "shading": "phong", "jitter": False, "termination": 1.0}
    med = {"type": "tfmedium", "data": constant_grid(0.5),
           "transfer_function": "0 0 0 0 0; 0.5 0.8 0.8 0.8 1.5; 1 0 0 0 0"}
    extra = {"sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 3.0}}
    img = np.array(mi.render(ortho_cube_scene(med, integrator=integ, background=0.5, res=12, extra=extra)))
    assert np.all(np.isfinite(img))
    ref = emission_absorption(0.8 * 0.1 * 0.5, 1.5, 2.0, 0.5)    # C k_a I_a, I_a = the constant env
    assert np.abs(img[inside_mask(12)] / ref - 1).max() < 1e-4
    hom = {"type": "homogeneous", "sigma_t": 1.5, "albedo": 0.8}
    img = np.array(mi.render(ortho_cube_scene(hom, integrator=integ | {"ambient": 2.0}, background=0.5, res=12,
                                              extra=extra)))
    ref = emission_absorption(0.8 * 0.1 * 2.0, 1.5, 2.0, 0.5)     # ambient parameter overrides
    assert np.abs(img[inside_mask(12)] / ref - 1).max() < 1e-4


def test_gradient_opacity_modulates_extinction():
    base = {"type": "dvr", "jitter": False, "termination": 1.0, "step_size": STEP}
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": BG},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(sphere_field()),
                                                "transfer_function": TF}}})
    o, d = np.array([[0.1, 0.2, 4.0]]), np.array([[0, 0, -1.0]])
    plain = render_rays(scene, o, d, integrator=mi.load_dict(base))
    ones = render_rays(scene, o, d, integrator=mi.load_dict(base | {"gradient_opacity": "0 1; 100 1"}))
    zero = render_rays(scene, o, d, integrator=mi.load_dict(base | {"gradient_opacity": "0 0; 100 0"}))
    half = render_rays(scene, o, d, integrator=mi.load_dict(base | {"gradient_opacity": "0 0.5; 100 0.5",
                                                                     "step_size": STEP / 2}))
    np.testing.assert_allclose(ones, plain, rtol=1e-6)
    np.testing.assert_allclose(zero, BG, rtol=1e-6)                 # no extinction: background only
    assert np.all(np.abs(half - plain) > 1e-3)


@pytest.mark.parametrize("variant", ["llvm_ad_mono", "llvm_ad_spectral"])
def test_phong_in_other_variants(variant):
    mi.set_variant(variant)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "dvr", "shading": "phong", "termination": 1.0},
        "sensor": perspective((0, 0, 4), 16, up=(0, 1, 0), fov=30, spp=4, rfilter=None),
        "sun": {"type": "directional", "direction": [-1, -1, -1], "irradiance": 1.5},
        "lamp": {"type": "point", "position": [2, 2, 2], "intensity": 4.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "data": grid_volume(sphere_field()), "transfer_function": TF}}})
    img = np.array(mi.render(scene))
    assert np.all(np.isfinite(img)) and img.max() > 0.05


def test_precomputed_gradients_are_built_once_and_rebuilt_on_new_data():
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "shading": "phong"},
                          "sun": {"type": "directional", "direction": [0, 0, -1]},
                          "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(sphere_field()),
                                                "transfer_function": TF}}})
    store = scene.integrator().store           # the integrator's: it prepares the frames
    mi.render(scene)
    first = [e["texture"] for e in store.entries("gradients")]
    mi.render(scene, seed=1)
    assert [e["texture"] for e in store.entries("gradients")] == first and first[0] is not None
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("data.data"))
    params[key] = mi.TensorXf(np.asarray(sphere_field(), np.float32)[..., None] * 0.5)
    params.update()
    mi.render(scene, seed=2)
    textures = [e["texture"] for e in store.entries("gradients")]
    assert len(textures) == 2 and textures[-1] is not first[0]


def test_resident_media_keep_their_own_caches():
    """Nine tfmedia rendered in turn (the bricks of one worker) each keep their macrocells: the
    second round builds none (each scene's integrator keeps its own; a store shared by all would
    hold the latest eight)."""
    from dvr_mi.media import adapters as media
    from dvr_mi.space import skipping
    scenes = [mi.load_dict({"type": "scene", "integrator": {"type": "dvr"},
                            "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
                            "cube": {"type": "cube", "bsdf": {"type": "null"},
                                     "interior": {"type": "tfmedium", "data": grid_volume(sphere_field()),
                                                  "transfer_function": TF, "scale": 1.0 + i}}}) for i in range(9)]
    for s in scenes:
        mi.render(s)
    built = []
    original = skipping.cell_ranges
    try:
        skipping.cell_ranges = media.cell_ranges = lambda *a: built.append(1) or original(*a)
        for s in scenes:
            mi.render(s, seed=1)
    finally:
        skipping.cell_ranges = media.cell_ranges = original
    assert built == []


# -- single scattering ------------------------------------------------------------------------
def slab_scene(integrator, sigma=1.0, albedo=0.8, E=2.0, lights=True):
    d = {"type": "scene", "integrator": integrator,
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "homogeneous", "sigma_t": sigma, "albedo": albedo}}}
    if lights:
        d["sun"] = {"type": "directional", "direction": [0, 0, -1], "irradiance": E}
    return mi.load_dict(d)


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_single_scatter_homogeneous_slab_closed_form(compositing):
    """Light straight down into the cube, camera rays straight down: a sample at depth s sees
    E e^{-sigma s} through its shadow ray, so the Riemann sum (dx dividing the depth 2) is the
    geometric series a E / 4 pi (1 - q) (1 - q^2N) / (1 - q^2), q = e^{-sigma dx}; as dx -> 0 it
    tends to a E / 4 pi (1 - e^{-4 sigma}) / 2."""
    sigma, a, E, dx = 1.0, 0.8, 2.0, 0.02
    integ = {"type": "dvr", "shading": "single_scatter", "jitter": False, "termination": 1.0,
             "step_size": dx, "compositing": compositing}
    o = np.array([[0.1, 0.2, 4.0], [0.5, -0.3, 4.0]])
    d = np.tile([0, 0, -1.0], (2, 1))
    L = render_rays(slab_scene(integ, sigma, a, E), o, d)
    q, N = np.exp(-sigma * dx), int(round(2 / dx))
    discrete = a * E / (4 * np.pi) * (1 - q) * (1 - q ** (2 * N)) / (1 - q * q)
    assert np.max(np.abs(L / discrete - 1)) < 1e-5
    continuous = a * E / (4 * np.pi) * (1 - np.exp(-4 * sigma)) / 2
    fine = render_rays(slab_scene(dict(integ, step_size=dx / 8), sigma, a, E), o, d)
    assert abs(fine[0, 0] / continuous - 1) < 0.2 * abs(L[0, 0] / continuous - 1)   # first order


def test_single_scatter_without_lights_traces_nothing():
    integ = {"type": "dvr", "shading": "single_scatter", "jitter": False, "termination": 1.0}
    scene = slab_scene(integ, lights=False)
    L = render_rays(scene, [[0.1, 0.2, 4.0]], [[0, 0, -1.0]])
    assert np.all(L == 0)


def test_single_scatter_hg_phase_and_opaque_shadow():
    """A forward-scattering HG medium lit from behind the camera is darker than isotropic, and an
    opaque plate between the light and the medium casts a full shadow."""
    base = {"type": "dvr", "shading": "single_scatter", "jitter": False, "termination": 1.0, "step_size": 0.02}
    def scene(phase=None, plate=False):
        med = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.8}
        if phase:
            med["phase"] = phase
        d = {"type": "scene", "integrator": base, "sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 2.0},
             "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": med}}
        if plate:
            d["plate"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, 2]).scale(3),
                          "bsdf": {"type": "diffuse"}}
        return mi.load_dict(d)
    o, d = [[0.1, 0.2, 4.0]], [[0, 0, -1.0]]
    iso = render_rays(scene(), o, d)[0, 0]
    fwd = render_rays(scene({"type": "hg", "g": 0.7}), o, d)[0, 0]
    assert 0 < fwd < 0.5 * iso                  # back-scattering towards the camera is weak for g > 0
    o2 = [[0.1, 0.2, 1.5]]                      # camera between plate and cube
    assert render_rays(scene(plate=True), o2, d)[0, 0] == 0.0


@pytest.mark.parametrize("variant", ["llvm_ad_mono", "llvm_ad_spectral"])
def test_single_scatter_in_other_variants(variant):
    mi.set_variant(variant)
    integ = {"type": "dvr", "shading": "single_scatter", "jitter": False, "termination": 1.0, "step_size": 0.02}
    scene = slab_scene(integ)
    scene = mi.load_dict({"type": "scene", "integrator": integ,
                          "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 4, "height": 4},
                                     "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]) @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
                                     "sampler": {"type": "independent", "sample_count": 16}},
                          "sun": {"type": "directional", "direction": [0, 0, -1], "irradiance": 2.0},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.8}}})
    img = np.array(mi.render(scene), dtype=np.float64)
    q, N = np.exp(-0.02), 100
    discrete = 0.8 * 2.0 / (4 * np.pi) * (1 - q) * (1 - q ** (2 * N)) / (1 - q * q)
    assert abs(img.mean() / discrete - 1) < (1e-4 if variant.endswith("mono") else 0.03)
