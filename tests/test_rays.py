"""Explicit rays and the pixel order of the dvr integrator's primary rays."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import perspective
from dvr_mi.render.pixels import tiled_pixels


@pytest.mark.parametrize("size", [(3, 5), (16, 16), (7, 1), (1, 9), (33, 17)])
def test_tiled_pixels_is_a_bijection(size):
    w, h = size
    p = tiled_pixels(dr.arange(mi.UInt32, w * h), w, h)
    xs, ys = np.array(p.x), np.array(p.y)
    assert xs.max() < w and ys.max() < h
    assert len(set(zip(xs.tolist(), ys.tolist()))) == w * h


def test_tiled_pixels_worked_numbers():
    p = tiled_pixels(dr.arange(mi.UInt32, 15), 3, 5)
    pairs = list(zip(np.array(p.x).tolist(), np.array(p.y).tolist()))
    assert pairs[:4] == [(0, 0), (0, 1), (0, 2), (0, 3)]
    assert pairs[4] == (1, 0) and pairs[12] == (0, 4) and pairs[14] == (2, 4)
    q = tiled_pixels(dr.arange(mi.UInt32, 16), 64, 64)        # one 16-lane packet: a 4 x 4 tile
    assert set(zip(np.array(q.x).tolist(), np.array(q.y).tolist())) == {(x, y) for x in range(4) for y in range(4)}


def test_dvr_crop_window_matches_the_full_image():
    """With the tiled order, every pixel still gets its own ray: a crop window (odd size, offset)
    of a deterministic render equals that window of the full image."""
    def scene(crop):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "dvr", "jitter": False},
            "sensor": perspective((2.5, 1.5, 3.0), (32, 24), up=(0, 1, 0), pixel_format="rgb", **crop,
                                  sampler={"type": "stratified", "sample_count": 1, "jitter": False}),  # centres
            "env": {"type": "constant", "radiance": 0.3},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "tfmedium", "filename": "marschner-lobb:16",
                                  "transfer_function": "0 1 0 0 0; 1 0 0 1 3"}}})
    full = np.array(mi.render(scene({})))
    crop = np.array(mi.render(scene({"crop_offset_x": 5, "crop_offset_y": 3, "crop_width": 13, "crop_height": 7})))
    assert crop.shape[:2] == (7, 13)
    assert np.abs(crop - full[3:10, 5:18]).max() <= 1e-6
    assert full.std() > 0.01                                  # the image has structure to misplace


def test_as_traced_is_what_trace_rays_traces_and_idempotent():
    from dvr_mi.validation.rays import as_traced
    rng = np.random.default_rng(2)
    o, d = rng.normal(size=(1000, 3)), rng.normal(size=(1000, 3))
    o1, d1 = as_traced(o, d)
    o2, d2 = as_traced(o1, d1)
    assert np.array_equal(o1, o2) and np.array_equal(d1, d2)
    assert np.array_equal(d1, d1.astype(np.float32)) and np.allclose(np.linalg.norm(d1, axis=1), 1, atol=1e-6)
