"""Empty-space skipping: conservative cell bounds, identical images with fewer samples."""

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import CT_HEAD, float32_rtol, scene_path
from dvr_mi.validation.reference_integrator import GridField
from dvr_mi.space.skipping import cell_ranges, chebyshev_distance, clear_cells, max_sigma_over_ranges, signed_distance
from dvr_mi.classification.transfer_function import compile_transfer_function, extinction_support
from dvr_mi.classification.transfer_function import parse_inline
from dvr_mi.validation.scenes import grid_volume, sensor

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
    bound = max_sigma_over_ranges(compile_transfer_function(tf, 4096), lo, hi)
    for l, h, b in zip(lo, hi, bound):
        dense = tf.evaluate(np.linspace(l, h, 400))[1].max()
        assert b >= dense - 1e-12
    assert np.sum(bound == 0) > 100          # most random ranges are empty for a narrow TF


@pytest.mark.parametrize("seed", range(4))
def test_empty_over_ranges_is_where_the_bound_is_zero(seed):
    """The zero-run test of empty cells agrees with the bound it replaces, interval by interval,
    on transfer functions with zero stretches inside, at the ends, and none at all."""
    from dvr_mi.space.skipping import empty_over_ranges
    rng = np.random.default_rng(seed)
    xs = np.sort(rng.uniform(0, 1, 12))
    sigma = np.where(rng.random(12) < 0.5, 0.0, rng.uniform(0.1, 3, 12))
    if seed == 3:
        sigma[:] = rng.uniform(0.1, 3, 12)                    # no zero anywhere
    rows = "; ".join(f"{x} 1 1 1 {s}" for x, s in zip(xs, sigma))
    compiled = compile_transfer_function(parse_inline(rows), 4096)
    lo = rng.uniform(-0.2, 1.2, 4000)
    hi = lo + rng.exponential(0.05, 4000)
    empty = empty_over_ranges(compiled, lo, hi)
    assert np.array_equal(empty, max_sigma_over_ranges(compiled, lo, hi) <= 0.0)
    assert empty.any() == (seed != 3) and not empty.all()
    assert empty_over_ranges(compiled, lo, hi, scale=0.0).all()


#: Samples along the longest ray through ml_scene's [-1, 1]^3 box at its default half-voxel step
#: (n = 64): 2 sqrt(3) / (1 / 64). Skipping leaves out samples that add exact zeros, so the two
#: images are the same sums (equal bit for bit where measured); the float32 bound of the samples
#: allows another CPU's rounding of the jumps.
ML_SAMPLES = int(np.ceil(2 * np.sqrt(3) * 64))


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
    assert np.abs(off[..., :3] - on[..., :3]).max() <= float32_rtol(ML_SAMPLES)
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
    # the same sums (skipped samples add zeros) over at most 2 sqrt(3) 32 samples a ray, radiances <= 1
    assert np.abs(imgs[0][..., :3] - imgs[1][..., :3]).max() <= float32_rtol(2 * np.sqrt(3) * 32)
    assert imgs[1][..., 3].sum() < 0.6 * imgs[0][..., 3].sum()


def test_new_transfer_function_rebuilds_the_macrocells():
    """Macrocells depend on the transfer function: a wide one leaves nothing to skip."""
    narrow = ml_scene({"type": "dvr", "steps_aov": True}, n=32)
    wide = ml_scene({"type": "dvr", "steps_aov": True}, n=32, tf="0 1 1 1 1; 1 1 1 1 1")
    s_narrow = np.array(mi.render(narrow))[..., 3].sum()
    s_wide = np.array(mi.render(wide))[..., 3].sum()
    assert s_wide > 2 * s_narrow


@pytest.mark.needs_data(CT_HEAD)
def test_ct_head_identical_with_skipping():
    imgs = []
    for skip in (False, True):
        scene = mi.load_file(scene_path("ct_head.xml"), res="48", spp="1")
        integ = mi.load_dict({"type": "dvr", "empty_space_skipping": skip, "jitter": False, "steps_aov": True})
        imgs.append(np.array(mi.render(scene, integrator=integ), dtype=np.float64))
    # the same sums over the head's longest chord, 2 sqrt(256^2 + 256^2 + 169^2) ~ 800 half-voxel steps
    assert np.abs(imgs[0][..., :3] - imgs[1][..., :3]).max() <= float32_rtol(800)
    assert imgs[1][..., 3].sum() < 0.5 * imgs[0][..., 3].sum()


# -- distance maps: the jumps' safety rests on them -----------------------------------------------
def brute_chebyshev(empty):
    full = np.argwhere(~empty)
    out = np.zeros(empty.shape, int)
    for c in np.argwhere(empty):
        out[tuple(c)] = np.abs(full - c).max(axis=1).min() if len(full) else 10 ** 9
    return out


def test_chebyshev_distance_worked_numbers_and_brute_force():
    assert chebyshev_distance(np.array([[[False, True, True, True]]])).tolist() == [[[0, 1, 2, 3]]]
    rng = np.random.default_rng(3)
    for shape, p in [((6, 7, 5), 0.9), ((9, 4, 8), 0.97), ((5, 5, 5), 0.5)]:
        empty = rng.random(shape) < p
        d = chebyshev_distance(empty, cap=4)
        assert np.array_equal(d, np.minimum(brute_chebyshev(empty), 4))


def test_signed_distance_blocks_are_uniform():
    """Every cell within |d| - 1 (Chebyshev) of a cell with distance d is of the same kind:
    what lets the march jump over an empty block and sample a full one without lookups."""
    assert signed_distance(np.array([[[False, False, True, True]]])).tolist() == [[[-2, -1, 1, 2]]]
    rng = np.random.default_rng(4)
    empty = rng.random((8, 9, 10)) < 0.8
    d = signed_distance(empty, cap=5)
    assert np.all((d > 0) == empty) and np.all(d != 0)
    for c in np.ndindex(empty.shape):
        r = abs(d[c]) - 1
        block = empty[tuple(slice(max(c[i] - r, 0), c[i] + r + 1) for i in range(3))]
        assert np.all(block == empty[c])


def test_extinction_support_bounds_the_table():
    assert extinction_support([0, 0, 0, 1, 0, 0, 0, 0], 0.0, 7.0) == (1.0, 5.0)
    assert extinction_support([1, 0, 0], 0.0, 2.0) == (-np.inf, 2.0)
    assert extinction_support([0, 0, 0], 0.0, 2.0) == (np.inf, -np.inf)
    # the real table of a medium: every data value outside the support has extinction exactly 0
    medium = mi.load_dict({"type": "tfmedium", "filename": "marschner-lobb:8", "transfer_function": NARROW_TF})
    s = mi.Float(np.linspace(-0.5, 1.5, 20001, dtype=np.float32))
    sigma, _ = medium.classify(s, dr.zeros(mi.Spectrum, dr.width(s)))
    outside = ~medium.may_extinguish(s)
    assert np.all(np.array(sigma[0])[np.array(outside)] == 0.0)
    assert np.mean(np.array(outside)) > 0.9          # a narrow TF: most values are skipped


def test_skipping_rotated_heterogeneous_grid_smaller_than_its_shape():
    """Mitsuba's media are empty outside their grid's bounding box, but a rotated grid clamps
    inside the corners of that box (non-zero beyond its faces): jumps over empty blocks must
    stop at the grid's faces."""
    n = 32
    c = -1 + (np.arange(n) + 0.5) * 2 / n
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    # non-zero on part of two faces only: the clamped values beyond them are non-zero, while
    # the empty cells next to them have large empty blocks reaching past the grid
    dens = np.where(((x < -0.85) | (z < -0.85)) & (y < -0.5), 2.0, 0.0)   # on the rays' exit side
    grid = {"type": "gridvolume", "data": mi.TensorXf(dens.astype(np.float32)[..., None]),
            "to_world": mi.ScalarTransform4f().rotate([0, 0, 1], 30).translate([-0.5, -0.5, -0.5])}
    imgs = []
    for skip in (False, True):
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr", "empty_space_skipping": skip,
                                                               "macrocell_size": 4},
                              "sensor": sensor("perspective_oblique", 24, 1),
                              "env": {"type": "constant", "radiance": 1.0},
                              "cube": {"type": "cube", "bsdf": {"type": "null"},
                                       "interior": {"type": "heterogeneous", "albedo": 0.5, "sigma_t": grid}}})
        imgs.append(np.array(mi.render(scene, seed=2), dtype=np.float64))
    # the same sums over the cube's diagonal, 2 sqrt(3) 32 samples at most (the box of a 32^3 grid)
    assert np.abs(imgs[0][..., :3] - imgs[1][..., :3]).max() <= float32_rtol(2 * np.sqrt(3) * 32)
    assert imgs[0][..., :3].min() < 0.9                 # the clamped slabs do absorb


def test_jumps_never_leave_the_grid():
    """An empty block's exit is clipped to the grid's faces (beyond them a heterogeneous medium
    clamps, so it need not be empty): t_exit <= the ray's exit from the grid's box."""
    from dvr_mi.space.skipping import MacrocellGrid
    bound = np.zeros((8, 8, 8))
    bound[0, 0, 0] = 1.0               # one full corner cell: the far cells' blocks reach past the grid
    grid = MacrocellGrid(bound <= 0.0, mi.ScalarTransform4f(), (32, 32, 32), 4)    # unit cube = world
    rng = np.random.default_rng(5)
    o = rng.uniform(0.7, 0.95, (500, 3))
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, i]) for i in range(3)]), mi.Vector3f(*[mi.Float(d[:, i]) for i in range(3)]))
    empty, t_exit = grid.empty_exit(grid.unit_ray(ray), mi.Float(0.0))
    t_box = np.min(np.where(d > 0, (1 - o) / d, -o / d), axis=1)
    assert np.all(np.array(empty))
    assert np.all(np.array(t_exit) <= t_box * (1 + 1e-6))
    assert np.mean(np.array(t_exit) > 0.2) > 0.3          # and the blocks are large (no cell-by-cell)


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 4, 5), (17, 2, 33)])
def test_clear_cells_is_the_corner_test_bit_for_bit(shape):
    """Every trilinear cell (one more per axis than voxels: the clamped half-voxel borders), its
    bit against its 8 corners' range tested one by one, across slabs of CLEAR_SLAB layers and
    with a word's bits in order; the worked numbers of the docstring."""
    assert list(clear_cells(np.zeros((1, 1, 1), np.float32), [(-np.inf, 1.0)])) == [0xFF]
    rng = np.random.default_rng(sum(shape))
    data = rng.integers(0, 5, shape).astype(np.float32)
    runs = [(-np.inf, 1.0), (2.0, 2.0), (3.5, np.inf)]
    words = clear_cells(data, runs)
    Z, Y, X = shape
    bits = np.unpackbits(words.view(np.uint8), bitorder="little")
    for cz in range(Z + 1):
        for cy in range(Y + 1):
            for cx in range(X + 1):
                corners = [data[min(max(z, 0), Z - 1), min(max(y, 0), Y - 1), min(max(x, 0), X - 1)]
                           for z in (cz - 1, cz) for y in (cy - 1, cy) for x in (cx - 1, cx)]
                lo, hi = float(min(corners)), float(max(corners))
                clear = any(lo >= a and hi <= b for a, b in runs)
                assert bits[(cz * (Y + 1) + cy) * (X + 1) + cx] == clear, (cz, cy, cx)
