"""Where a Mitsuba grid volume sits: world-to-unit maps, voxel sizes, the grid of a medium."""
import numpy as np
import pytest
import mitsuba as mi

import drjit as dr

from dvr_mi.space.grids import box_transform, grid_volume_of, printed_to_local, texels, trilinear, voxel_size, world_to_unit

T = mi.ScalarTransform4f


def gridvolume(to_world, shape=(4, 5, 6)):
    data = np.random.default_rng(0).random(shape + (1,)).astype(np.float32)
    return mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(data), "to_world": to_world})


def unit_points(transform, pts):
    return np.array([list(transform @ mi.ScalarPoint3f(*p)) for p in pts])


PLACEMENTS = {
    "axis-aligned": T().translate([-0.5, 0.2, -3]).scale([2, 0.7, 5]),
    "rotated": T().rotate([2 ** -0.5, 2 ** -0.5, 0], 35).translate([-0.6] * 3).scale(1.2),
    "rotated and sheared": T().rotate([0, 0, 1], 30).scale([2, 1, 0.5]).rotate([1, 0, 0], 20),
}


@pytest.mark.parametrize("name", PLACEMENTS)
def test_world_to_unit_is_the_volumes_own_map(name):
    """Corners and the centre of the grid's unit cube, mapped to world by the to_world the
    volume was built with, come back to the unit cube (exact for axis-aligned grids, to the
    printed six digits otherwise)."""
    to_world = PLACEMENTS[name]
    W = world_to_unit(gridvolume(to_world))
    unit = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1], [1, 1, 1], [0.5, 0.5, 0.5]], float)
    world = unit_points(to_world, unit)
    back = unit_points(W, world)
    tol = 1e-6 if name == "axis-aligned" else 2e-5
    np.testing.assert_allclose(back, unit, atol=tol)


def test_axis_aligned_grid_uses_the_exact_bounding_box():
    v = gridvolume(T().translate([0.1, 0.2, 0.3]).scale([1 / 3, 2 / 7, 5]))
    bb = v.bbox()
    np.testing.assert_array_equal(np.array(world_to_unit(v).matrix),
                                  np.array(box_transform(bb.min, bb.max).matrix))


def test_printed_matrix_is_read_from_the_string_form():
    v = gridvolume(T().rotate([0, 0, 1], 90))
    m = printed_to_local(v)
    assert m.shape == (4, 4)
    np.testing.assert_allclose(m[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-6)
    assert printed_to_local("GridVolume[ no matrix ]") is None


def test_voxel_size_follows_the_grid_axes():
    to_world = T().rotate([0, 0, 1], 30) @ T().scale([2, 1, 0.5])
    v = gridvolume(to_world, shape=(4, 5, 8))                     # X = 8, Y = 5, Z = 4
    np.testing.assert_allclose(voxel_size(world_to_unit(v), v.resolution()), [2 / 8, 1 / 5, 0.5 / 4], rtol=1e-5)


def test_grid_volume_of_a_heterogeneous_medium():
    v = {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 3, 4, 1), np.float32))}
    node, tensor = grid_volume_of(mi.load_dict({"type": "heterogeneous", "sigma_t": v}))
    assert isinstance(node, mi.Volume) and tensor.shape == (2, 3, 4, 1)
    assert grid_volume_of(mi.load_dict({"type": "homogeneous"})) == (None, None)


def test_texels_worked_numbers():
    lo, hi, w = texels(mi.Float([0.5, 0.1, 0.95]), 2)
    assert list(lo) == [0, 0, 1] and list(hi) == [1, 0, 1]
    assert list(w)[0] == pytest.approx(0.5)


@pytest.mark.parametrize("name", PLACEMENTS)
def test_trilinear_is_the_gridvolumes_own_interpolation(name):
    """The explicit interpolation (adjoint passes, precomputed gradients) against Mitsuba's
    gridvolume at random points in and around the grid (clamped outside)."""
    v = gridvolume(PLACEMENTS[name])
    data = mi.traverse(v)["data"]
    pts = np.random.default_rng(1).uniform(-0.2, 1.2, (500, 3))
    world = unit_points(PLACEMENTS[name], pts)
    p = mi.Point3f(*[mi.Float(world[:, i]) for i in range(3)])
    it = dr.zeros(mi.Interaction3f, 500)
    it.p = p
    ref = np.array(v.eval_1(it))
    got = np.array(trilinear(data.array, data.shape[2::-1], world_to_unit(v), p))
    np.testing.assert_allclose(got, ref, atol=2e-4 if name != "axis-aligned" else 1e-5)


def test_next_plane_and_cell_at_worked_numbers():
    """The float64 cell walk of the split rule: planes through voxel centres, the cell holding a
    stretch, clamped at the border as gridvolume clamps."""
    from dvr_mi.space.grids import cell_at, next_plane
    F = mi.Float64
    g0, gd = [F(-0.5), F(0.0), F(0.0)], [F(4.0), F(0.0), F(0.0)]
    assert float(next_plane(g0, gd, F(0.0))[0]) == 0.125
    assert float(next_plane(g0, gd, F(0.125))[0]) == 0.375
    # walking from plane to plane misses none: a t that lands on a plane rounded to just
    # before it must not stop the walk along that axis (the count of planes crossed)
    rng = np.random.default_rng(4)
    n = 2000
    g0 = [F(rng.uniform(-0.5, 20, n)) for _ in range(3)]
    gd = [F(rng.uniform(-9, 9, n)) for _ in range(3)]
    t, steps = F(np.zeros(n)), np.zeros(n, int)
    for _ in range(40):
        t_next = dr.minimum(next_plane(g0, gd, t), 1.0)
        steps += np.array(t_next < 1.0)
        t = F(np.array(t_next))
    expected = sum(np.abs(np.floor(np.array(g0[i]) + np.array(gd[i])) - np.floor(np.array(g0[i])))
                   for i in range(3))
    bad = np.flatnonzero(steps != expected)
    assert bad.size == 0, (bad[:5], steps[bad[:5]], expected[bad[:5]])
    # 2 x 1 x 1 voxels: corner (i, j, k) at 4 i + 2 j + k, x first
    index, p = cell_at((2, 1, 1), [F(0.25), F(0.0), F(0.0)], [F(0.0)] * 3, F(0.0), F(0.0))
    assert [int(index[4 * i][0]) for i in (0, 1)] == [0, 1] and float(p[0][0]) == 0.25
    index, p = cell_at((2, 1, 1), [F(-0.25), F(0.0), F(0.0)], [F(0.0)] * 3, F(0.0), F(0.0))
    assert [int(index[4 * i][0]) for i in (0, 1)] == [0, 0] and float(p[0][0]) == 0.75


def test_world_to_unit64_is_the_float32_box_in_float64():
    from dvr_mi.space.grids import world_to_unit64
    vol = mi.load_dict({"type": "gridvolume", "data": mi.TensorXf(np.zeros((2, 2, 2, 1), np.float32)),
                        "to_world": mi.ScalarTransform4f().translate([0.1, -1, 2]).scale([0.3, 2, 1])})
    m = world_to_unit64(vol)
    bb = vol.bbox()
    lo, hi = np.array(list(bb.min), np.float64), np.array(list(bb.max), np.float64)
    np.testing.assert_allclose(m[:3, :3] @ lo + m[:3, 3], 0, atol=1e-15)
    np.testing.assert_allclose(m[:3, :3] @ hi + m[:3, 3], 1, atol=1e-15)


def test_corner_range():
    from dvr_mi.space.grids import corner_range
    c = [[[mi.Float64(4 * i + 2 * j + k) for k in (0, 1)] for j in (0, 1)] for i in (0, 1)]
    lo, hi = corner_range(c)
    assert (float(lo[0]), float(hi[0])) == (0.0, 7.0)
