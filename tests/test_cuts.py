"""dvr's clip_planes and crop: a segment cut exactly where it meets a plane or the crop box."""
import math

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.scenes import grid_volume

SIGMA, COLOUR, BG = 1.3, 0.8, 0.3


def constant_cube():
    """A tfmedium of constant data over [-1, 1]^3: extinction SIGMA, colour COLOUR (grey)."""
    return mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": BG},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "tfmedium", "data": grid_volume(np.full((4, 4, 4), 0.5)),
                                               "transfer_function": f"0 {COLOUR} {COLOUR} {COLOUR} {SIGMA}; "
                                                                    f"1 {COLOUR} {COLOUR} {COLOUR} {SIGMA}"}}})


def closed_form(length):
    """Emission-absorption through a constant slab of ``length``, over the background."""
    T = np.exp(-SIGMA * np.asarray(length))
    return COLOUR * (1.0 - T) + T * BG


def down_rays(n=16):
    """Rays straight down (-z) through the cube from z = 4, spread over x, y in (-0.9, 0.9)."""
    x, y = np.meshgrid(np.linspace(-0.9, 0.9, n), np.linspace(-0.9, 0.9, n))
    o = np.stack([x.ravel(), y.ravel(), np.full(n * n, 4.0)], 1)
    return o, np.tile([0.0, 0.0, -1.0], (n * n, 1)), x.ravel(), y.ravel()


@pytest.mark.parametrize("quadrature", ["riemann", "preintegrated", "split"])
def test_a_plane_cuts_each_segment_where_it_meets_it(quadrature):
    """The plane z = 0.5 - 0.25 x, keeping the side below it: each ray's path in the medium runs
    from the plane down to z = -1, 1.5 - 0.25 x long."""
    o, d, x, _ = down_rays()
    integrator = mi.load_dict({"type": "dvr", "quadrature": quadrature, "jitter": False,
                               "clip_planes": "0 0 0.5 -0.25 0 -1"})
    got = render_rays(constant_cube(), o, d, integrator=integrator)[:, 0]
    assert np.allclose(got, closed_form(1.5 - 0.25 * x), rtol=2e-5, atol=0)


def test_planes_keep_what_all_of_them_keep_and_a_ray_along_one_keeps_its_side():
    o, d, x, y = down_rays()
    integrator = mi.load_dict({"type": "dvr", "jitter": False, "clip_planes": "0 0 0 0 0 1; 0.25 0 0 -1 0 0"})
    got = render_rays(constant_cube(), o, d, integrator=integrator)[:, 0]
    # z >= 0 (length 1) where x <= 0.25; nothing beyond it (the rays run parallel to that plane)
    assert np.allclose(got, np.where(x <= 0.25, closed_form(1.0), BG), rtol=2e-5, atol=0)


def test_crop_keeps_a_box_of_the_volume_in_its_own_fractions():
    """z in the volume's first quarter ([-1, -0.5]) and x in its first half: 0.5 long, else none."""
    o, d, x, _ = down_rays()
    integrator = mi.load_dict({"type": "dvr", "jitter": False, "crop": "0 0 0 0.5 1 0.25"})
    got = render_rays(constant_cube(), o, d, integrator=integrator)[:, 0]
    assert np.allclose(got, np.where(x < 0.0, closed_form(0.5), BG), rtol=2e-5, atol=0)


def test_moving_a_plane_compiles_nothing():
    """The planes are read from memory: a render with another plane reuses every kernel."""
    scene = constant_cube()
    sensor = {"type": "orthographic", "film": {"type": "hdrfilm", "width": 8, "height": 8}}
    scene = mi.load_dict({"type": "scene", "sensor": sensor, "env": {"type": "constant", "radiance": BG},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": scene.shapes()[0].interior_medium()}})
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for k, offset in enumerate((0.1, 0.3)):
            integrator = mi.load_dict({"type": "dvr", "clip_planes": f"0 0 {offset} 0 0.2 -1"})
            dr.kernel_history()
            dr.eval(mi.render(scene, integrator=integrator, seed=k))
            history = [h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
        assert history and all(h["cache_hit"] for h in history)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


@pytest.mark.parametrize("props, match", [
    ({"clip_planes": "0 0 0 0 0 0"}, r"parameter 'clip_planes': plane 0 has a zero normal"),
    ({"clip_planes": "0 0 0 1 0"}, r"parameter 'clip_planes': plane 0: each plane is 'px py pz nx ny nz'"),
    ({"clip_planes": "0 0 x 1 0 0"}, r"parameter 'clip_planes': each plane is"),
    ({"clip_planes": "0 0 0 inf 0 0"}, r"parameter 'clip_planes': .*finite numbers"),
    ({"crop": "0 0 0 0.5 0.5"}, r"parameter 'crop': 'x0 y0 z0 x1 y1 z1'"),
    ({"crop": "0.5 0 0 0.5 1 1"}, r"parameter 'crop': the box .* is empty, inverted or outside the volume"),
    ({"crop": "0 0 0 1.5 1 1"}, r"parameter 'crop': the box .* is empty, inverted or outside the volume"),
])
def test_bad_cuts_are_refused_by_name(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "dvr", **props})


def test_a_cut_projection_is_the_interpolants_over_the_kept_part():
    """``maximum`` with ``split`` and a plane: the largest value of the data over the kept part
    of each ray (a linear ramp in z: the value at the plane, or at the volume's far face)."""
    n = 16
    z = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    ramp = np.broadcast_to(z[:, None, None], (n, n, n)).copy()
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"},
                                                    "interior": {"type": "tfmedium", "data": grid_volume(ramp),
                                                                 "transfer_function": "-2 0 0 0 1; 2 1 1 1 1"}}})
    o, d, x, _ = down_rays(8)
    integrator = mi.load_dict({"type": "dvr", "blend": "maximum", "quadrature": "split",
                               "clip_planes": "0 0 0.2 -0.25 0 -1"})
    value = render_rays(scene, o, d, integrator=integrator)[:, 0] * 4.0 - 2.0
    # below the plane z = 0.2 - 0.25 x the largest z is the plane's (within the clamped grid's
    # interior, z < 1 - 1/16)
    assert np.allclose(value, 0.2 - 0.25 * x, atol=2e-6)
    assert math.isclose(float(value.max()), 0.2 + 0.25 * 0.9, abs_tol=2e-6)


def test_a_volume_file_renders_cut_and_projected_from_the_command_line(tmp_path):
    """``dvr-mi render VOLUME -D blend=... -D clip_planes=...``: the volume's scene carries the
    integrator's blend, quadrature, window, iso values and planes as defaults; a blend its rule
    cannot take is one line."""
    import subprocess
    import sys
    z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0
    np.save(tmp_path / "v.npy", np.exp(-8.0 * ((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2)).astype(np.float32))

    def cli(*defines):
        return subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", "v.npy", "-o", "out.exr", "-D", "res=24",
                               "-D", "spp=1", *[a for d in defines for a in ("-D", d)]],
                              capture_output=True, text=True, cwd=tmp_path)
    cut = cli("blend=maximum", "quadrature=split", "clip_planes=0 0 0 0 0 -1")
    assert cut.returncode == 0, cut.stderr
    whole = mi.Bitmap(str(tmp_path / "out.exr"))
    assert cli("blend=maximum", "quadrature=split").returncode == 0
    assert not np.array_equal(np.array(whole), np.array(mi.Bitmap(str(tmp_path / "out.exr"))))
    assert cli("blend=maximum", "window=0.2 0.9").returncode == 0
    grey = np.array(mi.Bitmap(str(tmp_path / "out.exr")))
    assert np.allclose(grey[..., 0], grey[..., 1]) and grey.max() > 0.5        # a grey through the window
    iso = cli("blend=isosurface", "iso_values=0.5", "shading=phong")
    assert iso.returncode == 0, iso.stderr
    bad = cli("blend=maximum", "quadrature=adaptive")
    assert bad.returncode == 1 and not (tmp_path / "bad.exr").exists()
    assert bad.stderr.strip().endswith("parameter 'blend' 'maximum' takes quadrature 'riemann' (sampled) or 'split' "
                                       "(exact), got quadrature 'adaptive'"), bad.stderr


def cut_cube(**cuts):
    """:func:`constant_cube` with the medium's own ``clip_planes`` / ``crop``."""
    props = {"type": "tfmedium", "data": grid_volume(np.full((4, 4, 4), 0.5)),
             "transfer_function": f"0 {COLOUR} {COLOUR} {COLOUR} {SIGMA}; 1 {COLOUR} {COLOUR} {COLOUR} {SIGMA}", **cuts}
    return mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": BG},
                         "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": props}})


@pytest.mark.parametrize("quadrature", ["riemann", "split"])
def test_a_mediums_own_cuts_are_the_integrators(quadrature):
    """tfmedium's ``clip_planes`` and ``crop`` cut dvr's segments as the integrator's do: the same
    image, bit for bit."""
    o, _, _, _ = down_rays()
    d = np.tile(np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0]), (len(o), 1))      # oblique
    cuts = {"clip_planes": "0 0 0.5 -0.25 0.1 -1", "crop": "0.1 0 0 1 0.8 1"}
    by_medium = render_rays(cut_cube(**cuts), o, d, integrator=mi.load_dict({"type": "dvr", "quadrature": quadrature,
                                                                             "jitter": False}))
    by_integrator = render_rays(constant_cube(), o, d, integrator=mi.load_dict(
        {"type": "dvr", "quadrature": quadrature, "jitter": False, **cuts}))
    assert np.array_equal(by_medium, by_integrator)
    assert np.abs(by_medium - render_rays(constant_cube(), o, d, integrator=mi.load_dict(
        {"type": "dvr", "quadrature": quadrature, "jitter": False}))).max() > 0.05


def test_volpath_sees_a_cut_medium_empty_where_it_is_cut():
    """volpath through the cut cube, absorption only (black colour): its transmittance per ray is
    exp(-sigma L) of the kept length (the plane z = 0.5 - 0.25 x: L = 1.5 - 0.25 x). volpath's
    estimate of T is delta tracking's: each sample 0 or 1, so its mean over N
    samples has a standard deviation sqrt(T (1 - T) / N); 5 of them allowed per ray, and their
    mean must be within 4 sigma of 0."""
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": 1.0},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(np.full((4, 4, 4), 0.5)),
                                                "transfer_function": f"0 0 0 0 {SIGMA}; 1 0 0 0 {SIGMA}",
                                                "clip_planes": "0 0 0.5 -0.25 0 -1"}}})
    o, d, x, _ = down_rays(8)
    N = 4096
    got = render_rays(scene, o, d, integrator=mi.load_dict({"type": "volpath", "max_depth": 64}), spp=N)[:, 0]
    T = np.exp(-SIGMA * (1.5 - 0.25 * x))
    sd = np.sqrt(T * (1 - T) / N)
    z = (got - T) / sd
    assert np.abs(z).max() < 5.0 and abs(z.mean()) * np.sqrt(len(z)) < 4.0, (z.max(), z.mean())


def test_a_mediums_bad_cuts_are_refused_by_name():
    with pytest.raises(Exception, match=r"tfmedium: parameter 'clip_planes': plane 0 has a zero normal"):
        cut_cube(clip_planes="0 0 0 0 0 0")
    with pytest.raises(Exception, match=r"tfmedium: parameter 'crop': the box .* is empty"):
        cut_cube(crop="0 0 0 0 1 1")


def test_another_iso_value_or_window_compiles_nothing():
    """Iso values and a window are read from memory, as the planes are: a render with others
    reuses every kernel."""
    sensor = {"type": "orthographic", "film": {"type": "hdrfilm", "width": 8, "height": 8}}
    scene = mi.load_dict({"type": "scene", "sensor": sensor, "env": {"type": "constant", "radiance": BG},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "tfmedium", "data": grid_volume(np.linspace(0, 1, 64).reshape(4, 4, 4)),
                                                "transfer_function": "0 0 0 0 1; 1 1 1 1 1"}}})
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for props in ({"blend": "isosurface", "iso_values": "0.3"}, {"blend": "maximum", "window": "0 1"}):
            for k, value in enumerate(("0.3", "0.6") if "iso_values" in props else ("0 1", "0.2 0.5")):
                key = "iso_values" if "iso_values" in props else "window"
                integrator = mi.load_dict({"type": "dvr", **props, key: value})
                dr.kernel_history()
                dr.eval(mi.render(scene, integrator=integrator, seed=k))
                history = [h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
            assert history and all(h["cache_hit"] for h in history), props
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
