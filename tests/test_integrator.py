"""The dvr integrator against closed forms (constant media, several shapes, backgrounds)."""
import re

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import (constant_grid, perspective, error_text, emission_absorption, inside_mask, ortho_cube_scene,
                      scene_path)
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.scenes import radiancemeter

SIGMAS = [1e-3, 0.1, 1.0, 10.0, 50.0]
BACKGROUNDS = [0.0, 0.5, 2.0]
TOL = 1e-4   # relative, per ray, float32, jitter off


def homogeneous(sigma, albedo=0.8):
    return {"type": "homogeneous", "sigma_t": sigma, "albedo": albedo}


def tf_constant(sigma, colour=(0.8, 0.8, 0.8), value=0.5):
    """tfmedium over constant data (0.5) whose transfer function maps 0.5 to (colour, sigma)."""
    r, g, b = colour
    return {"type": "tfmedium", "data": constant_grid(value),
            "transfer_function": f"0 0 0 0 0; 0.5 {r} {g} {b} {sigma}; 1 0 0 0 0"}


def rel_err(a, ref):
    return np.abs(a - ref) / np.maximum(np.abs(ref), 1e-30)


@pytest.mark.parametrize("make_medium", [homogeneous, tf_constant], ids=["homogeneous", "tfmedium"])
@pytest.mark.parametrize("sigma", SIGMAS)
@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_ortho_cube_matches_closed_form(make_medium, sigma, compositing):
    res = 48
    integ = {"type": "dvr", "jitter": False, "termination": 1.0, "compositing": compositing}
    for bg in BACKGROUNDS:
        img = np.array(mi.render(ortho_cube_scene(make_medium(sigma), integrator=integ,
                                                  background=bg, res=res)), dtype=np.float64)
        ref = emission_absorption(0.8, sigma, 2.0, bg)
        inside = inside_mask(res)
        assert rel_err(img[inside], ref).max() <= TOL, (sigma, bg)
        assert np.abs(img[~inside] - bg).max() <= 1e-6 * max(bg, 1)   # rays that miss: background


@pytest.mark.parametrize("make_medium", [homogeneous, tf_constant], ids=["homogeneous", "tfmedium"])
@pytest.mark.parametrize("sigma", SIGMAS)
def test_sphere_chords_per_ray(make_medium, sigma):
    """Unit sphere, rays along -z at distance d from the centre: chord 2 sqrt(1 - d^2)."""
    scene = mi.load_file(scene_path("constant_sphere.xml"))
    params = {"type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
              "env": {"type": "constant", "radiance": 0.5},
              "sphere": {"type": "sphere", "bsdf": {"type": "null"}, "interior": make_medium(sigma)}}
    scene = mi.load_dict(params)
    d = np.concatenate([np.linspace(0, 0.99, 34), [0.999]])
    phi = np.linspace(0, 2 * np.pi, len(d), endpoint=False)
    o = np.stack([d * np.cos(phi), d * np.sin(phi), np.full_like(d, 4.0)], 1)
    L = render_rays(scene, o, np.tile([0, 0, -1.0], (len(d), 1)))
    ref = emission_absorption(0.8, sigma, 2 * np.sqrt(1 - d ** 2), 0.5)
    assert rel_err(L[:, 0], ref).max() <= TOL


def test_radiancemeter_through_sphere_centre_and_off_centre():
    """Mitsuba's own radiancemeter sensor: exp-attenuated background plus emission."""
    for d in (0.0, 0.6):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
            "sensor": radiancemeter([d, 0, 4], [0, 0, -1]),
            "env": {"type": "constant", "radiance": 0.5},
            "sphere": {"type": "sphere", "bsdf": {"type": "null"}, "interior": homogeneous(1.5)}})
        L = np.array(mi.render(scene))[0, 0, 0]
        ref = emission_absorption(0.8, 1.5, 2 * np.sqrt(1 - d * d), 0.5)
        assert abs(L / ref - 1) <= TOL


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e6])
@pytest.mark.parametrize("inside", [False, True])
def test_radiancemeter_at_any_world_scale(scale, inside):
    """Mitsuba's radiancemeter moves its rays' origin 8.9e-5 world units forward; dvr starts
    them at the sensor's position, so a scene of size 1e-6 is seen (Mitsuba's volpath sees only
    the background there: the offset ray starts beyond the whole scene)."""
    origin = [0.1, 0.2, 0.0 if inside else 4.0]
    scene = {"type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
             "sensor": radiancemeter([x * scale for x in origin], [0, 0, -1]),
             "env": {"type": "constant", "radiance": 0.5},
             "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale(scale),
                      "interior": homogeneous(1.3 / scale)}}
    L = np.array(mi.render(mi.load_dict(scene)))[0, 0, 0]
    assert L == pytest.approx(emission_absorption(0.8, 1.3, 1.0 if inside else 2.0, 0.5), rel=TOL)
    if scale == 1e-6 and not inside:
        scene["integrator"] = {"type": "volpath"}
        assert np.array(mi.render(mi.load_dict(scene), spp=16))[0, 0, 0] == pytest.approx(0.5)


def pixel_footprint_reference(res, fov_deg, dist, sigma, bg, sub=32):
    """Per-pixel mean of the closed form over each pixel's footprint (sub x sub midpoints), and
    the within-pixel standard deviation. Perspective camera on the axis of a unit sphere: only
    the ray's distance from the centre matters, so the image's orientation does not."""
    tan = np.tan(np.radians(fov_deg) / 2)
    u = (np.arange(res * sub) + 0.5) / (res * sub) * 2 - 1
    x, y = np.meshgrid(u * tan, u * tan)
    dirs = np.stack([x, y, -np.ones_like(x)], -1)
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    o = np.array([0, 0, dist])
    b = dirs @ o                     # ray o + t dirs, |p| = 1
    disc = b * b - (dist * dist - 1)
    chord = np.where(disc > 0, 2 * np.sqrt(np.maximum(disc, 0)), 0.0)
    L = emission_absorption(0.8, sigma, chord, bg).reshape(res, sub, res, sub)
    return L.mean(axis=(1, 3)), L.std(axis=(1, 3))


@pytest.mark.parametrize("sigma", [1e-3, 1.0, 50.0])
def test_perspective_sphere_pixel_footprints(sigma):
    res, spp, fov = 24, 256, 35.0
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
        "sensor": perspective((0, 0, 4), res, up=(0, 1, 0), fov=fov, spp=spp, sampler="stratified",
                              pixel_format="rgb"),
        "env": {"type": "constant", "radiance": 0.5},
        "sphere": {"type": "sphere", "bsdf": {"type": "null"}, "interior": homogeneous(sigma)}})
    img = np.array(mi.render(scene), dtype=np.float64)[..., 0]
    mean, std = pixel_footprint_reference(res, fov, 4.0, sigma, 0.5)
    # Within-pixel variation makes each pixel a Monte Carlo estimate of the footprint mean:
    # allow 5 standard errors (independent-sample bound; stratification only lowers it) + TOL.
    tol = TOL * mean + 5 * std / np.sqrt(spp) + 1e-7
    assert np.all(np.abs(img - mean) <= tol), np.abs(img - mean).max()
    assert (std == 0).sum() > res * res // 4    # many pixels are exact (wholly in or out)


def test_two_cubes_in_a_row_compose():
    """Rays through two media one behind the other: c1 a1 + (1 - a1)(c2 a2 + (1 - a2) bg)."""
    def cube(x, sigma, albedo):
        return {"type": "cube", "bsdf": {"type": "null"},
                "to_world": mi.ScalarTransform4f().translate([0, 0, x]) @ mi.ScalarTransform4f().scale(0.5),
                "interior": homogeneous(sigma, albedo)}
    for compositing in ("front_to_back", "back_to_front"):
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "jitter": False,
                                                              "termination": 1.0, "compositing": compositing},
                              "env": {"type": "constant", "radiance": 0.3},
                              "near": cube(1.0, 2.0, 0.9), "far": cube(-1.0, 0.7, 0.2)})
        o = np.array([[0.1, 0.2, 4.0], [0.3, -0.2, 4.0], [0.8, 0.0, 4.0]])
        L = render_rays(scene, o, np.tile([0, 0, -1.0], (3, 1)))[:, 0]
        a1, a2 = 1 - np.exp(-2.0), 1 - np.exp(-0.7)
        ref = 0.9 * a1 + (1 - a1) * (0.2 * a2 + (1 - a2) * 0.3)
        assert rel_err(L[:2], ref).max() <= TOL
        assert abs(L[2] - 0.3) <= 1e-6            # misses both cubes


def test_envmap_background_attenuated():
    """I0 from an envmap: red above the horizon, blue below. Seen through the cube (albedo 0, no
    emission) it is multiplied by exp(-sigma D); the environment's own eval is the reference."""
    env = np.zeros((8, 16, 3), np.float32)
    env[:4] = [1.0, 0.0, 0.0]
    env[4:] = [0.0, 0.0, 1.0]
    sigma = 0.7
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
                          "env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
                          "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": homogeneous(sigma, 0.0)}})
    o = np.array([[0.2, -4.0, 0.3], [0.2, 4.0, 0.3], [5.0, 5.0, 5.0]])
    d = np.array([[0, 1.0, 0], [0, -1.0, 0], [0, 1.0, 0]])   # the first two cross D = 2
    L = render_rays(scene, o, d)
    si = dr.zeros(mi.SurfaceInteraction3f, 3)
    si.wi = -mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])
    bg = np.array(scene.environment().eval(si), dtype=np.float64).T
    T = np.array([np.exp(-2 * sigma), np.exp(-2 * sigma), 1.0])[:, None]
    assert np.abs(L - T * bg).max() <= TOL * bg.max()
    assert bg[0, 0] > 0.5 and bg[1, 2] > 0.5 and bg[0, 2] < 0.1   # +y red, -y blue


def test_no_emitter_means_black_background():
    img = np.array(mi.render(ortho_cube_scene(homogeneous(1.0, 0.5), background=None, res=12)))
    inside = inside_mask(12)
    assert np.allclose(img[~inside], 0.0)
    assert rel_err(img[inside], 0.5 * (1 - np.exp(-2.0))).max() <= TOL


def test_background_false_drops_I0():
    integ = {"type": "dvr", "jitter": False, "termination": 1.0, "background": False}
    img = np.array(mi.render(ortho_cube_scene(homogeneous(1.0), integrator=integ, res=12)))
    assert np.allclose(img[~inside_mask(12)], 0.0)


@pytest.mark.parametrize("scene_file,defines", [
    ("marschner_lobb.xml", {"res": "32", "spp": "2", "n": "32"}),
    ("demo.xml", {"res": "32", "spp": "2", "n": "32"}),
])
def test_front_to_back_equals_back_to_front(scene_file, defines):
    """Same samples, two compositing orders: equal to float32 round-off (heterogeneous data,
    jitter on: the same per-ray offsets are used by both). Round-off grows at most like
    n_steps x eps (eps = 6e-8) relative, n_steps <= the cube's diagonal / step."""
    scene = mi.load_file(scene_path(scene_file), **defines)
    imgs = []
    for compositing in ("front_to_back", "back_to_front"):
        integ = mi.load_dict({"type": "dvr", "compositing": compositing, "termination": 1.0})
        imgs.append(np.array(mi.render(scene, integrator=integ, seed=3), dtype=np.float64))
    n_steps = 2 * np.sqrt(3) / (0.5 * 2 / int(defines["n"]))
    assert np.abs(imgs[0] - imgs[1]).max() <= n_steps * 6e-8 * max(imgs[0].max(), 1.0)
    assert imgs[0].std() > 1e-3     # a non-trivial image


def test_early_termination_bias_is_bounded():
    """Stopping at opacity A = termination loses at most (1 - termination) x the radiance behind."""
    scene_args = dict(background=1.0, res=12)
    exact = np.array(mi.render(ortho_cube_scene(homogeneous(4.0, 0.0), **scene_args)))
    for term in (0.5, 0.9, 0.99):
        integ = {"type": "dvr", "jitter": False, "termination": term, "step_size": 0.01}
        img = np.array(mi.render(ortho_cube_scene(homogeneous(4.0, 0.0), integrator=integ, **scene_args)))
        err = np.abs(img - exact)[inside_mask(12)]
        assert err.max() <= (1 - term) * 1.0 + 1e-6
        assert err.max() > 0      # it did stop early (exp(-8) < 1 - term)


def test_jitter_averages_to_the_integral_of_a_linear_density():
    """sigma = k (x + 1) along +x over the cube: jittered samples are unbiased for the optical
    depth, so the mean transmittance over many rays approaches exp(-2k) much faster than the
    deterministic Riemann sum's first-order error."""
    n = 8
    ramp = np.broadcast_to(((np.arange(n) + 0.5) / n * 2)[None, None, :, None], (n, n, n, 1)).astype(np.float32)
    k, step = 0.6, 0.25
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": 1.0},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": k,
                                                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(ramp),
                                                            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    o, d = np.array([[-4.0, 0.1, 0.2]]), np.array([[1.0, 0, 0]])
    exact = np.exp(-2 * k)   # trilinear clamp of this ramp is exact except in the edge half-voxels
    # the clamped half-voxels at both ends change the integral: compute it exactly
    h = 1.0 / n                        # half voxel in world units (voxel = 2/n)
    tau = k * (2.0 - 0 * h)            # ramp mean is 1 over [-1, 1]: the clamped ends are symmetric
    exact = np.exp(-tau)
    det = render_rays(scene, o, d, integrator=mi.load_dict({"type": "dvr", "jitter": False, "step_size": step, "termination": 1.0}))[0, 0]
    jit = render_rays(scene, o, d, spp=4096, integrator=mi.load_dict({"type": "dvr", "step_size": step, "termination": 1.0}))[0, 0]
    assert abs(det - exact) > 1e-3                   # first-order bias of the left Riemann sum
    assert abs(jit - exact) < 0.25 * abs(det - exact)


@pytest.mark.parametrize("variant", ["llvm_ad_mono", "llvm_ad_spectral"])
def test_other_variants_match_closed_form(variant):
    mi.set_variant(variant)
    for make_medium in (homogeneous, tf_constant):
        scene = ortho_cube_scene(make_medium(1.0, ) if make_medium is homogeneous else tf_constant(1.0, (0.5, 0.5, 0.5)),
                                 background=0.5, res=12)
        img = np.array(mi.render(scene), dtype=np.float64)
        c = 0.8 if make_medium is homogeneous else 0.5
        ref = emission_absorption(c, 1.0, 2.0, 0.5)
        # spectral: a grey albedo comes back as a flat spectrum, but the film's spectrum -> sRGB
        # conversion of 4 random wavelengths adds noise at 1 spp: compare the image mean
        inside = inside_mask(12)
        tol = TOL if variant.endswith("mono") else 0.02
        assert rel_err(img[inside].mean(), ref) <= tol


def test_default_step_sizes():
    from dvr_mi.media.scene_media import SceneMedia
    grid = constant_grid(0.5, n=64)
    scene = ortho_cube_scene({"type": "heterogeneous", "sigma_t": grid}, res=6)
    assert SceneMedia(scene).default_step() == pytest.approx(0.5 * 2 / 64)
    scene = ortho_cube_scene(tf_constant(1.0) | {"data": grid}, res=6)
    assert SceneMedia(scene).default_step() == pytest.approx(0.5 * 2 / 64)
    scene = ortho_cube_scene(homogeneous(1.0), res=6)
    assert SceneMedia(scene).default_step() == pytest.approx(2 * np.sqrt(3) / 512)


def test_too_many_steps_is_an_error_not_a_hang():
    integ = {"type": "dvr", "step_size": 1e-9}
    with pytest.raises(Exception) as e:
        mi.render(ortho_cube_scene(homogeneous(1.0), integrator=integ, res=6))
    assert re.search(r"parameter 'step_size' = 1e-09 needs up to 3\.46e\+09 steps.*max_steps = 16777216",
                     error_text(e.value))


def test_opaque_surface_ends_the_ray():
    """A diffuse (non-null) shape inside the medium: the ray stops there and sees its emission."""
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
                          "env": {"type": "constant", "radiance": 0.5},
                          "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": homogeneous(1.0, 0.0)},
                          "wall": {"type": "rectangle", "bsdf": {"type": "diffuse"},
                                   "emitter": {"type": "area", "radiance": 2.0}}})
    for compositing in ("front_to_back", "back_to_front"):
        integ = mi.load_dict({"type": "dvr", "jitter": False, "termination": 1.0, "compositing": compositing})
        L = render_rays(scene, [[0.1, 0.1, 4.0]], [[0, 0, -1.0]], integrator=integ)[0, 0]
        assert L == pytest.approx(2.0 * np.exp(-1.0), rel=TOL)


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_steps_aov_counts_samples(compositing):
    """Inside the cube every ray crosses D = 2: ceil(2 / dx) samples; outside none."""
    integ = {"type": "dvr", "jitter": False, "termination": 1.0, "step_size": 0.03,
             "steps_aov": True, "compositing": compositing}
    img = np.array(mi.render(ortho_cube_scene(homogeneous(1.0), integrator=integ, res=12)))
    assert img.shape == (12, 12, 4)
    steps = img[..., 3]
    inside = inside_mask(12)
    assert np.all(steps[inside] == np.ceil(2 / 0.03)) and np.all(steps[~inside] == 0)
    ref = emission_absorption(0.8, 1.0, 2.0, 0.5)
    assert rel_err(img[inside][:, :3], ref).max() <= TOL


@pytest.mark.parametrize("compositing", ["front_to_back", "back_to_front"])
def test_camera_inside_a_medium(compositing):
    """A radiancemeter at the cube's centre with the cube's medium as sensor medium: the ray
    crosses 1 unit of medium to the face (and then sees the background)."""
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "jitter": False, "termination": 1.0, "compositing": compositing},
        "fog": homogeneous(1.3, 0.6) | {"id": "fog"},
        "sensor": radiancemeter([0, 0, 0], [1, 0.2, 0.1], medium="fog"),
        "env": {"type": "constant", "radiance": 0.5},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})
    L = np.array(mi.render(scene))[0, 0, 0]
    D = np.linalg.norm([1, 0.2, 0.1])          # to the face x = 1
    assert L == pytest.approx(emission_absorption(0.6, 1.3, D, 0.5), rel=TOL)


def render_kernels():
    """Hashes of the render kernels (one lane per pixel of the 16 x 16 film) in the kernel
    history: equal hashes are the same compiled kernel (whether or not it came from the cache)."""
    return sorted(str(k["hash"]) for k in dr.kernel_history([dr.KernelType.JIT]) if k["size"] == 16 * 16)


def test_step_size_sweep_does_not_recompile():
    """The step is an opaque value: a sweep of step sizes reuses the compiled render kernel."""
    scene = mi.load_file(scene_path("marschner_lobb.xml"), res="16", spp="1", n="16")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        kernels = []
        for step in (0.05, 0.02, 0.011, 0.007):
            dr.kernel_history_clear()
            img = mi.render(scene, integrator=mi.load_dict({"type": "dvr", "step_size": step}))
            dr.eval(img)
            kernels.append(render_kernels())
        assert kernels[0] and all(k == kernels[0] for k in kernels)        # one kernel, reused
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_transfer_function_sweep_does_not_recompile():
    """set_transfer_function() rebuilds the table with coefficients read from memory: a sweep of
    transfer functions re-renders with the compiled kernel, and the image follows the function."""
    # objects of earlier tests that wait for the garbage collector are live instances to Dr.Jit:
    # with two media alive, the first kernel dispatches over them, the next ones call directly
    import gc
    gc.collect()
    scene = mi.load_file(scene_path("marschner_lobb.xml"), res="16", spp="1", n="16")
    medium = scene.shapes()[0].interior_medium()
    integ = mi.load_dict({"type": "dvr", "step_size": 0.02, "jitter": False})
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        means, kernels = [], []
        for peak in (None, 2.0, 3.0, 9.0, 27.0, 5.0):
            if peak is not None:          # the first render: the scene's own transfer function
                medium.set_transfer_function(f"0 0 0 0 0; 0.4 0 0 0 0; 0.5 0 0 0 {peak}; 0.6 0 0 0 0; 1 0 0 0 0")
            dr.kernel_history_clear()
            img = mi.render(scene, integrator=integ)
            dr.eval(img)
            kernels.append(render_kernels())
            means.append(float(np.array(img).mean()))
        assert kernels[0] and all(k == kernels[0] for k in kernels), kernels       # one kernel, reused
        means = means[1:]
        assert means[0] > means[1] > means[2] > means[3]          # more extinction, less background seen
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def render_kernel_ops(integrator, lights=False):
    """Operation count of the render kernel (one lane per pixel of the 16 x 16 film)."""
    scene = mi.load_file(scene_path("marschner_lobb.xml"), res="16", spp="1", n="16")
    if lights:
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr"}, "sensor": scene.sensors()[0],
                              "cube": scene.shapes()[0], "env": {"type": "constant", "radiance": 0.1},
                              "sun": {"type": "directional", "direction": [-1, -1, -1]}})
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        dr.eval(mi.render(scene, integrator=mi.load_dict(dict(integrator, type="dvr"))))
        return sum(k["operation_count"] for k in dr.kernel_history([dr.KernelType.JIT]) if k["size"] == 16 * 16)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


@pytest.mark.parametrize("off,on", [
    ({"jitter": False}, {"jitter": True}),
    ({"background": False}, {"background": True}),
    ({"empty_space_skipping": False}, {"empty_space_skipping": True}),
    ({"shading": "emission"}, {"shading": "phong"}),
], ids=["jitter", "background", "skipping", "shading"])
def test_features_that_are_off_emit_no_code(off, on):
    """A feature that is off is not in the kernel at all (not merely masked): fewer operations.
    (Early termination is the exception by design: its threshold is read from memory, inf when
    off, so that changing it reuses the kernel; it costs one comparison per step.)"""
    lights = on.get("shading") == "phong"
    assert render_kernel_ops(off, lights) < render_kernel_ops(on, lights)


def test_rays_that_miss_every_medium_take_no_samples():
    scene = mi.load_file(scene_path("marschner_lobb.xml"), res="32", spp="1", n="16")
    img = np.array(mi.render(scene, integrator=mi.load_dict({"type": "dvr", "steps_aov": True, "jitter": False})))
    no_samples = img[..., 3] == 0                              # channel 3: the steps AOV (rgb film)
    assert 0.1 < no_samples.mean() < 0.9                       # some rays miss the cube, some hit it
    corner = img[0, 0, 3], img[0, -1, 3], img[-1, 0, 3], img[-1, -1, 3]
    assert corner == (0.0, 0.0, 0.0, 0.0)                      # the image corners see past the cube


@pytest.mark.parametrize("shading, quadrature, compositing, counts", [
    ("emission", "riemann", "front_to_back", (1, 4, 36)),       # 36: a part a pixel
    ("phong", "split", "front_to_back", (1, 5)),
    ("emission", "preintegrated", "back_to_front", (1, 5))])
def test_a_frame_in_parts_is_the_frame(shading, quadrature, compositing, counts):
    """render_parts (the command line's progress) traces the frame a part at a time: each sample
    draws what it draws in one render, and the image is mi.render's bit for bit, however many
    parts (a part boundary in the middle of nowhere, parts of one pixel's samples)."""
    from dvr_mi.render.integrator import part_count
    scene = mi.load_file(scene_path("demo.xml"), res="6", spp="3", n="24")
    integrator = mi.load_dict({"type": "dvr", "shading": shading, "quadrature": quadrature,
                               "compositing": compositing})
    ref = np.array(mi.render(scene, integrator=integrator, seed=5))
    seen = []
    for parts in counts:
        img = integrator.render_parts(scene, seed=5, parts=parts, progress=lambda d, t, u: seen.append((d, t, u)))
        assert np.array_equal(np.array(img), ref), parts
    assert seen[-1] == (counts[-1], counts[-1], "tiles") and len(seen) == sum(counts)
    assert part_count(6 * 6 * 3) == 1 and part_count(2048 * 2048 * 4) == 8


@pytest.mark.parametrize("props", [
    {"shading": "phong", "jitter": True},
    {"quadrature": "split", "steps_aov": True},
    {"blend": "maximum", "jitter": True}])
def test_a_rectangle_of_a_frame_is_that_rectangle_of_the_frame(props):
    """render_rectangle (a brick's pixels) traces only its rectangle's rays, each with the numbers
    its pixel draws in a whole render (pixel and step jitter): the whole render's pixels there,
    bit for bit, radiance and AOVs; rectangles of a sliver, one pixel, a band's last rows (a
    SIMD packet's lanes past the end) and the whole frame."""
    scene = mi.load_file(scene_path("demo.xml"), res="21", spp="1", n="24")
    integrator = mi.load_dict({"type": "dvr", **props})
    whole = np.array(mi.render(scene, integrator=integrator, seed=7), np.float32)
    whole = np.concatenate([whole[..., :3], whole[..., whole.shape[-1] - len(integrator.aov_names()):]], axis=-1)
    for row, col, h, w in [(3, 5, 9, 7), (20, 0, 1, 21), (10, 10, 1, 1), (17, 2, 4, 13), (0, 0, 21, 21)]:
        part = integrator.render_rectangle(scene, scene.sensors()[0], 7, (row, col, h, w))
        assert part.shape == (h, w, whole.shape[-1])
        assert np.array_equal(part, whole[row:row + h, col:col + w]), (row, col, h, w)
    assert integrator.render_rectangle(scene, scene.sensors()[0], 7, (4, 4, 0, 3)).shape == (0, 3, whole.shape[-1])


def test_rectangles_of_other_places_and_sizes_compile_nothing():
    """A brick's rectangle moves and changes size with every camera move: its place and size are
    opaque, so that a second rectangle replays the first one's kernels (Dr.Jit's kernel history:
    every kernel a cache hit)."""
    scene = mi.load_file(scene_path("demo.xml"), res="24", spp="1", n="24")
    integrator = mi.load_dict({"type": "dvr", "jitter": True})
    integrator.render_rectangle(scene, scene.sensors()[0], 1, (2, 3, 9, 11))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        integrator.render_rectangle(scene, scene.sensors()[0], 2, (7, 1, 13, 5))
        kernels = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert kernels and all(k["cache_hit"] for k in kernels), [k.get("cache_hit") for k in kernels]
