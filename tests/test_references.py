"""Closed forms and the camera rays behind the footprint references."""
import numpy as np
import pytest
import mitsuba as mi

from conftest import perspective
from dvr_mi.validation.references import (box_chord, emission_absorption, footprint_average, linear_density_depth,
                               pixel_rays, slabs_radiance, sphere_chord)


def test_closed_forms():
    assert emission_absorption(0.8, 2.0, 0.5) == pytest.approx(0.8 * (1 - np.exp(-2)) + 0.5 * np.exp(-2))
    assert emission_absorption(0.3, 1e-12, 1.0) == pytest.approx(1.0 - 0.7e-12, rel=1e-15)
    assert linear_density_depth(1.0, 2.0, 3.0) == 12.0
    # slabs: one slab of sigma l equals the constant closed form; order matters
    assert slabs_radiance([0.7], [2.0], [1.5], 0.2) == pytest.approx(emission_absorption(0.7, 3.0, 0.2))
    a = slabs_radiance([1.0, 0.0], [1.0, 1.0], [1.0, 1.0], 0.0)
    b = slabs_radiance([0.0, 1.0], [1.0, 1.0], [1.0, 1.0], 0.0)
    assert a == pytest.approx(1 - np.exp(-1)) and b == pytest.approx(np.exp(-1) * (1 - np.exp(-1)))


def test_chords():
    o = np.array([[0.6, 0, 4], [0, 0, 0], [2, 0, 4]])
    d = np.array([[0, 0, -1.0], [1, 0, 0], [0, 0, -1.0]])
    np.testing.assert_allclose(sphere_chord(o, d), [1.6, 1.0, 0.0])
    np.testing.assert_allclose(box_chord(o, d), [2.0, 1.0, 0.0])
    diag = np.array([[-4, -4, -4.0]]), np.array([[1, 1, 1.0]]) / np.sqrt(3)
    assert box_chord(*diag)[0] == pytest.approx(2 * np.sqrt(3))


def test_pixel_rays_follow_mitsubas_image_orientation():
    """An off-centre cube (to +x, +y): the footprint reference must match dvr's image pixel by
    pixel, which fails if pixel_rays flipped or transposed the image."""
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "dvr", "jitter": False, "termination": 1.0},
        "sensor": perspective((0, 0, 5), (16, 12), up=(0, 1, 0), spp=64, sampler="stratified"),
        "env": {"type": "constant", "radiance": 0.5},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "to_world": mi.ScalarTransform4f().translate([0.9, 0.5, 0]) @ mi.ScalarTransform4f().scale(0.6),
                 "interior": {"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.9}}})
    img = np.array(mi.render(scene), dtype=np.float64)[..., 0]
    o, d = pixel_rays(scene.sensors()[0], 1)
    assert o.shape == (12, 16, 1, 3)
    mean, std = footprint_average(scene.sensors()[0], lambda o, d: emission_absorption(
        0.9, 2.0 * box_chord(o, d, (0.3, -0.1, -0.6), (1.5, 1.1, 0.6)), 0.5), sub=16)
    assert np.all(np.abs(img - mean) <= 1e-4 * mean + 5 * std / 8 + 1e-7)
    assert np.abs(img - mean[::-1]).max() > 0.05 and np.abs(img - mean[:, ::-1]).max() > 0.05
