"""The scene's media as the integrator sees them: Mitsuba's own media placed as Mitsuba places
them (empty outside the grid's bounding box, the bounding shape cutting it), whatever the grid's
placement; the same grid as a ``heterogeneous`` medium and as a ``tfmedium`` gives one image."""
import numpy as np
import pytest
import mitsuba as mi

from conftest import float32_rtol
from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from dvr_mi.media.scene_media import SceneMedia
from dvr_mi.validation.scenes import sensor
from dvr_mi.validation.studies.placement import T, bodies_dict, box, placements

COLOUR = 0.8
PLACEMENTS = placements()     # the conftest has set a variant at collection time


LINEAR_TF = f"0 {COLOUR} {COLOUR} {COLOUR} 0; 1 {COLOUR} {COLOUR} {COLOUR} 1"


def medium(kind, grid_to_world, data, scale=1.0, tf=LINEAR_TF):
    grid = {"type": "gridvolume", "to_world": grid_to_world, "data": mi.TensorXf(data.astype(np.float32)[..., None])}
    if kind == "heterogeneous":
        return {"type": "heterogeneous", "albedo": COLOUR, "scale": scale, "sigma_t": grid}
    # LINEAR_TF: sigma = data x scale exactly, colour 0.8: the heterogeneous medium's emission
    return {"type": "tfmedium", "data": grid, "scale": scale, "transfer_function": tf}


def placement_scene(placement, kind, data_fn=marschner_lobb_grid, res=24, tf=LINEAR_TF, **integ):
    d = {"type": "scene", "sensor": sensor("perspective_oblique", res, 1, fov=24),
         "env": {"type": "constant", "radiance": 0.3},
         "integrator": {"type": "dvr", "jitter": False, "termination": 1.0, "step_size": 0.01, **integ}}
    d.update(bodies_dict(PLACEMENTS[placement], lambda b: medium(kind, b.grid, data_fn(b.n), b.scale, tf)))
    return mi.load_dict(d)


def render(scene):
    return np.array(mi.render(scene), np.float64)


#: Samples along the longest ray of placement_scene: the diagonal of the [-1, 1]^3 cube in its
#: steps of 0.01 (the float32 bound of two renders of the same samples, conftest.float32_rtol).
SAMPLES = int(np.ceil(2 * np.sqrt(3) / 0.01))


@pytest.mark.parametrize("placement", PLACEMENTS)
def test_heterogeneous_and_tfmedium_agree_in_every_placement(placement):
    """tfmedium clips to its box itself; heterogeneous through Mitsuba's intersect_aabb. Before
    that clip, a grid partly outside its cube gave 0.48 against 0.71 (mean transmittance)."""
    het = render(placement_scene(placement, "heterogeneous"))
    tf = render(placement_scene(placement, "tfmedium"))
    # the same samples, classified by two codes (Mitsuba's grid lookup, tfmedium's texture)
    assert np.abs(het - tf).max() <= float32_rtol(SAMPLES) * np.abs(tf).max()


def test_grid_partly_outside_its_shape_is_empty_outside_the_grid():
    """A grid on [-0.5, 1.5]^3 in the cube [-1, 1]^3: a ray along -z at (x, y) = (-0.75, -0.75)
    crosses the cube but not the grid, so it sees the background alone; one at (0.25, 0.25)
    crosses both, and the medium's emission (0.8) outweighs the background it hides."""
    from dvr_mi.validation.rays import render_rays
    scene = placement_scene("grid partly outside the shape", "heterogeneous")
    L = render_rays(scene, [[-0.75, -0.75, 4.0], [0.25, 0.25, 4.0]], [[0, 0, -1.0]] * 2)
    assert L[0] == pytest.approx([0.3] * 3, rel=1e-6)            # background, unattenuated
    assert np.all(L[1] > 0.31)


def sparse(n):
    """Marschner-Lobb above 0.7 only: many macrocells are empty."""
    return np.maximum(marschner_lobb_grid(n) - 0.7, 0.0) * 4


#: zero extinction for data below 0.05: the empty cells of :func:`sparse` are empty for it
SPARSE_TF = f"0 {COLOUR} {COLOUR} {COLOUR} 0; 0.05 {COLOUR} {COLOUR} {COLOUR} 0; 2 {COLOUR} {COLOUR} {COLOUR} 2"


@pytest.mark.parametrize("placement", ["rotated grid", "grid partly outside the shape", "non-uniformly scaled grid",
                                       "two media, one inside the other"])
@pytest.mark.parametrize("kind", ["heterogeneous", "tfmedium"])
def test_skipping_follows_the_grid_wherever_it_sits(placement, kind):
    """Macrocells in the grid's own frame (a rotated grid's too): the same image with and
    without skipping, and fewer samples."""
    imgs = [render(placement_scene(placement, kind, sparse, tf=SPARSE_TF, empty_space_skipping=s, steps_aov=True))
            for s in (False, True)]
    # skipped samples add exact zeros: the same sums
    np.testing.assert_allclose(imgs[1][..., :3], imgs[0][..., :3], rtol=0, atol=float32_rtol(SAMPLES))
    assert imgs[1][..., -1].sum() < 0.9 * imgs[0][..., -1].sum()


@pytest.mark.parametrize("kind", ["heterogeneous", "tfmedium"])
def test_back_to_front_clips_like_front_to_back(kind):
    scene = placement_scene("grid partly outside the shape", kind)
    b2f = render(placement_scene("grid partly outside the shape", kind, compositing="back_to_front"))
    np.testing.assert_allclose(b2f, render(scene), rtol=float32_rtol(SAMPLES), atol=1e-7)   # the other order


def linear_field_scene(kind, to_world, n=12, g=(0.3, -0.2, 0.5), c=2.0):
    """A grid whose voxel centres hold g . p + c at their world positions p."""
    u = (np.arange(n) + 0.5) / n
    Z, Y, X = np.meshgrid(u, u, u, indexing="ij")
    m = np.array(to_world.matrix, np.float64)
    world = np.stack([X, Y, Z], -1) @ m[:3, :3].T + m[:3, 3]
    data = world @ np.asarray(g) + c
    d = {"type": "scene", "integrator": {"type": "dvr"},
         "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium(kind, to_world, data)}}
    return mi.load_dict(d), np.asarray(g)


@pytest.mark.parametrize("kind", ["heterogeneous", "tfmedium"])
@pytest.mark.parametrize("mode", ["precomputed", "on_the_fly"])
def test_gradients_of_a_rotated_grid_are_world_gradients(kind, mode):
    """Central differences of a linear field are exact: the gradient at interior points of a
    rotated, non-uniformly scaled grid is the field's world gradient (sigma = data for both
    media), so the grid's own frame is used, not its bounding box."""
    to_world = T().rotate([0, 0, 1], 30) @ T().rotate([1, 0, 0], 20) @ box([-0.6, -0.4, -0.5], [0.6, 0.4, 0.5])
    scene, g = linear_field_scene(kind, to_world)
    media = SceneMedia(scene)
    media.prepare_gradients(mode)
    pts = np.random.default_rng(0).uniform(0.3, 0.7, (64, 3))
    m = np.array(to_world.matrix, np.float64)
    p = pts @ m[:3, :3].T + m[:3, 3]
    grad, _ = media.gradient(mi.UInt32(0), mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)]), mode, True)
    got = np.stack([np.array(grad[i]) for i in range(3)], 1)
    np.testing.assert_allclose(got, np.tile(g, (64, 1)), atol=2e-4)


def test_default_step_is_half_the_smallest_voxel_edge_of_a_placed_grid():
    to_world = T().rotate([0, 0, 1], 40) @ box([-0.5, -0.5, -0.5], [0.5, 0.25, 0.5])     # edges 1, 0.75, 1
    scene, _ = linear_field_scene("heterogeneous", to_world, n=12)
    assert SceneMedia(scene).default_step() == pytest.approx(0.5 * 0.75 / 12, rel=1e-5)
