"""dvr_mi/space/geometry.py: which meshes are axis-aligned boxes, which scenes are one box of medium, and
the box walk of the integrator against its general walk through surfaces."""

import numpy as np
import pytest

import mitsuba as mi

from conftest import perspective
import dvr_mi.render.context as context_module
import dvr_mi.render.walks as walks
from dvr_mi.space.geometry import box_of_mesh, single_box


def mesh_arrays(shape):
    p = mi.traverse(shape)
    return np.array(p["vertex_positions"]), np.array(p["faces"])


def cube(to_world=None, **extra):
    d = {"type": "cube", **extra}
    if to_world is not None:
        d["to_world"] = to_world
    return d


@pytest.mark.parametrize("to_world, box", [
    (None, ((-1, -1, -1), (1, 1, 1))),
    (mi.ScalarTransform4f().scale([124, 124, 82]), ((-124, -124, -82), (124, 124, 82))),
    (mi.ScalarTransform4f().translate([1, 2, 3]).scale(0.5), ((0.5, 1.5, 2.5), (1.5, 2.5, 3.5))),
])
def test_scaled_and_translated_cubes_are_boxes(to_world, box):
    lo, hi = box_of_mesh(*mesh_arrays(mi.load_dict(cube(to_world))))
    assert np.allclose(lo, box[0]) and np.allclose(hi, box[1])


def test_other_meshes_are_not_boxes():
    positions, faces = mesh_arrays(mi.load_dict(cube()))
    f = faces.reshape(-1, 3)
    assert box_of_mesh(positions, f[:-1]) is None                           # one triangle missing
    assert box_of_mesh(positions, np.concatenate([f, f[:1]])) is None       # one face covered twice
    rotated = mi.load_dict(cube(mi.ScalarTransform4f().rotate([0, 0, 1], 30)))
    assert box_of_mesh(*mesh_arrays(rotated)) is None
    # a triangle across the inside of the box
    inner = np.concatenate([positions.reshape(-1, 3), [[-1, -1, -1], [1, 1, 1], [1, -1, 1]]])
    assert box_of_mesh(inner, np.concatenate([f, [[len(inner) - 3, len(inner) - 2, len(inner) - 1]]])) is None


def scene_dict(shapes, sensor_medium=None, integrator=None, env=True):
    sensor = perspective((2.2, 1.4, 1.7), 20)
    if sensor_medium is not None:
        sensor["to_world"] = mi.ScalarTransform4f().look_at([0.2, 0.1, 0.0], [1, 0.3, 0.2], [0, 0, 1])
        sensor["medium"] = {"type": "ref", "id": sensor_medium}
    lights = {"light": {"type": "directional", "direction": [-1, -0.3, -0.6], "irradiance": 2.0}}
    if env:
        lights["env"] = {"type": "constant", "radiance": 0.3}
    return {"type": "scene", "integrator": integrator or {"type": "dvr"}, "sensor": sensor, **lights, **shapes}


TF = "0 0 0 0 0; 0.4 0.2 0.5 0.9 0; 0.5 1 0.8 0.3 12; 0.6 0.9 0.3 0.1 2; 1 0.5 0.5 0.5 0"


def medium(id_=None):
    d = {"type": "tfmedium", "filename": "marschner-lobb:16", "transfer_function": TF}
    return d | ({"id": id_} if id_ else {})


def test_which_scenes_are_one_box():
    box = cube(bsdf={"type": "null"}, interior=medium())
    assert single_box(mi.load_dict(scene_dict({"c": box}))) is not None
    not_boxes = [
        {"c": box, "d": cube(mi.ScalarTransform4f().translate([3, 0, 0]), bsdf={"type": "null"})},   # two shapes
        {"c": {"type": "sphere", "bsdf": {"type": "null"}, "interior": medium()}},                     # no mesh
        {"c": cube(bsdf={"type": "diffuse"}, interior=medium())},                                       # opaque
        {"c": cube(bsdf={"type": "null"})},                                                            # no medium
        {"c": cube(mi.ScalarTransform4f().rotate([0, 0, 1], 20), bsdf={"type": "null"}, interior=medium())},
    ]
    for shapes in not_boxes:
        assert single_box(mi.load_dict(scene_dict(shapes))) is None, shapes


def render(sc, walk, seed=3):
    """The image by the box walk, or (``walk``) by the surface walk: checked to be the one run."""
    original, surface = context_module.single_box, walks.surface_front_to_back
    calls = []
    walks.surface_front_to_back = lambda *args: calls.append(1) or surface(*args)
    if walk:
        context_module.single_box = lambda *a, **k: None
    try:
        img = np.array(mi.render(sc, seed=seed), np.float64)
    finally:
        context_module.single_box, walks.surface_front_to_back = original, surface
    assert bool(calls) == walk
    return img


@pytest.mark.parametrize("integrator, inside, env", [
    ({"type": "dvr"}, False, True),
    ({"type": "dvr", "jitter": False, "shading": "phong"}, False, True),
    ({"type": "dvr", "compositing": "back_to_front", "jitter": False}, False, True),
    # shadow rays to a directional light only: no random numbers (an environment is sampled per
    # sample, and a ray with one step more or less would shift its random stream)
    ({"type": "dvr", "shading": "single_scatter", "jitter": False}, False, False),
    ({"type": "dvr", "jitter": False, "termination": 1.0}, True, True),
])
def test_box_walk_equals_the_surface_walk(integrator, inside, env):
    """The slab test finds the box's faces where Embree does, to float32 rounding of the distance
    (about 1e-7 of it): samples move by that much. 1e-4 relative to the image's largest value
    bounds it with a margin for the transfer function's steepest ramp (12 per unit data)."""
    shapes = {"c": cube(mi.ScalarTransform4f().scale([1.0, 0.8, 0.6]), bsdf={"type": "null"},
                        interior=medium("m") if inside else medium())}
    sc = mi.load_dict(scene_dict(shapes, sensor_medium="m" if inside else None, integrator=integrator, env=env))
    assert single_box(sc, sc.sensors()[0]) is not None
    box, walk = render(sc, walk=False), render(sc, walk=True)
    assert np.isfinite(box).all() and box.max() > 0.05
    assert np.abs(box - walk).max() <= 1e-4 * walk.max(), np.abs(box - walk).max()
