"""Empty-space skipping: conservative cell bounds, identical images with fewer samples."""
import os

import numpy as np
import pytest
import mitsuba as mi

from conftest import CT_HEAD, scene_path
from dvr_mi.reference_integrator import GridField
from dvr_mi.skipping import cell_ranges, max_sigma_over_ranges
from dvr_mi.transfer_function import parse_inline
from validation.common import grid_volume, sensor

NARROW_TF = "0 0 0 0 0; 0.47 0 0 0 0; 0.5 1 0.8 0.3 30; 0.53 0 0 0 0; 1 0 0 0 0"


def test_cell_ranges_bound_the_trilinear_interpolant():
    rng = np.random.default_rng(0)
    grid = rng.random((10, 9, 11))
    block = 4
    lo, hi = cell_ranges(grid, block)
    field = GridField(grid, (0, 0, 0), (11, 9, 10))          # unit voxels
    p = rng.uniform(0, 1, (20000, 3)) * [11, 9, 10]
    cell = np.minimum((p // block).astype(int), np.array(lo.shape[::-1]) - 1)
    v = field.value(p)
    assert np.all(v >= lo[cell[:, 2], cell[:, 1], cell[:, 0]] - 1e-12)
    assert np.all(v <= hi[cell[:, 2], cell[:, 1], cell[:, 0]] + 1e-12)


def test_max_sigma_is_conservative():
    tf = parse_inline(NARROW_TF)
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 1, 500)
    hi = np.minimum(lo + rng.uniform(0, 0.2, 500), 1)
    bound = max_sigma_over_ranges(tf, lo, hi, 4096)
    for l, h, b in zip(lo, hi, bound):
        dense = tf.evaluate(np.linspace(l, h, 400))[1].max()
        assert b >= dense - 1e-12
    assert np.sum(bound == 0) > 100          # most random ranges are empty for a narrow TF


def ml_scene(integrator, n=64, tf=NARROW_TF, lights=None):
    d = {"type": "scene", "integrator": integrator, "sensor": sensor("perspective_oblique", 48, 2),
         "env": {"type": "constant", "radiance": 0.2},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "tfmedium", "filename": f"marschner-lobb:{n}", "transfer_function": tf}}}
    d.update(lights or {})
    return mi.load_dict(d)


@pytest.mark.parametrize("shading,lights", [
    ("emission", None),
    ("phong", {"sun": {"type": "directional", "direction": [-1, -1, -1]}}),
    ("single_scatter", {"sun": {"type": "directional", "direction": [-1, -1, -1]}}),
])
def test_skipping_gives_the_same_image_with_fewer_samples(shading, lights):
    imgs = []
    for skip in (False, True):
        integ = {"type": "dvr", "shading": shading, "empty_space_skipping": skip, "steps_aov": True}
        imgs.append(np.array(mi.render(ml_scene(integ, lights=lights), seed=5), dtype=np.float64))
    off, on = imgs
    assert np.abs(off[..., :3] - on[..., :3]).max() <= 1e-5
    assert off[..., :3].max() > 0.05
    assert on[..., 3].sum() < 0.5 * off[..., 3].sum()       # samples actually evaluated


def test_skipping_heterogeneous_medium_with_empty_regions():
    n = 32
    c = -1 + (np.arange(n) + 0.5) * 2 / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    dens = np.where(x * x + y * y + z * z < 0.3, 3.0, 0.0)
    imgs = []
    for skip in (False, True):
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "empty_space_skipping": skip, "steps_aov": True},
                              "sensor": sensor("perspective_oblique", 32, 2),
                              "env": {"type": "constant", "radiance": 1.0},
                              "cube": {"type": "cube", "bsdf": {"type": "null"},
                                       "interior": {"type": "heterogeneous", "albedo": 0.5, "sigma_t": grid_volume(dens)}}})
        imgs.append(np.array(mi.render(scene, seed=2), dtype=np.float64))
    assert np.abs(imgs[0][..., :3] - imgs[1][..., :3]).max() <= 1e-5
    assert imgs[1][..., 3].sum() < 0.6 * imgs[0][..., 3].sum()


def test_new_transfer_function_rebuilds_the_macrocells():
    """Macrocells depend on the transfer function: a wide one leaves nothing to skip."""
    narrow = ml_scene({"type": "dvr", "steps_aov": True}, n=32)
    wide = ml_scene({"type": "dvr", "steps_aov": True}, n=32, tf="0 1 1 1 1; 1 1 1 1 1")
    s_narrow = np.array(mi.render(narrow))[..., 3].sum()
    s_wide = np.array(mi.render(wide))[..., 3].sum()
    assert s_wide > 2 * s_narrow


@pytest.mark.skipif(not os.path.exists(CT_HEAD), reason="CT head absent: apt-get install invesalius-examples")
def test_ct_head_identical_with_skipping():
    imgs = []
    for skip in (False, True):
        scene = mi.load_file(scene_path("ct_head.xml"), res="48", spp="1")
        integ = mi.load_dict({"type": "dvr", "empty_space_skipping": skip, "jitter": False, "steps_aov": True})
        imgs.append(np.array(mi.render(scene, integrator=integ), dtype=np.float64))
    assert np.abs(imgs[0][..., :3] - imgs[1][..., :3]).max() <= 1e-5
    assert imgs[1][..., 3].sum() < 0.5 * imgs[0][..., 3].sum()
