"""Frozen frames (dvr_mi/render/frozen.py): replayed kernels give the traced image bit for bit, and a new
camera, transfer function, step, seed or data of the same shape reuses the recording."""
import math

import numpy as np
import pytest

import drjit as dr
import mitsuba as mi

from conftest import first_medium, perspective
from dvr_mi.core.constants import owned_tensor
from dvr_mi.render.frozen import FrozenRenderer, frame_inputs

TF = "0 0 0 0 0; {lo} 0.9 0.7 0.4 0; 0.7 1 0.9 0.8 6; 1 1 1 1 8"


def camera(angle):
    return mi.ScalarTransform4f().look_at([3 * math.cos(angle), 3 * math.sin(angle), 1.2], [0, 0, 0], [0, 0, 1])


def scene(shading="emission", jitter=True, res=24, quadrature="riemann"):
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "shading": shading, "jitter": jitter, "quadrature": quadrature},
        "sensor": perspective((3 * math.cos(0.3), 3 * math.sin(0.3), 1.2), res),      # camera(0.3)
        "env": {"type": "constant", "radiance": 0.2},
        "light": {"type": "directional", "direction": [-1, -0.5, -1], "irradiance": 2.0},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": "marschner-lobb:20",
                              "transfer_function": TF.format(lo=0.45)}}})


def assert_same(frozen, traced):
    a, b = np.array(frozen), np.array(traced)
    assert a.shape == b.shape and np.isfinite(a).all()
    assert np.array_equal(a, b), f"frozen frame differs from the traced one by {np.abs(a - b).max():g}"


@pytest.mark.parametrize("shading, quadrature", [("emission", "riemann"), ("phong", "riemann"),
                                                 ("emission", "split"), ("phong", "split")])
def test_frozen_frames_equal_traced_frames_and_reuse_the_recording(shading, quadrature):
    """``split`` too: its per-cell transparency bits, rebuilt for a new transfer function or
    new data, are read as the frame's inputs (it walks segments whole: no step to change)."""
    sc = scene(shading, quadrature=quadrature)
    fr = FrozenRenderer(sc)
    params = mi.traverse(sc)
    medium = first_medium(sc)
    key = next(k for k in params.keys() if k.endswith("interior_medium.data.data"))
    data = np.array(params[key])
    changes = [
        lambda: None,
        lambda: None,           # the second frame may record once more (Dr.Jit's auto-opaque pass)
        lambda: (params.__setitem__("sensor.to_world", camera(1.1)), params.update()),
        lambda: medium.set_transfer_function(TF.format(lo=0.3)),
        *([lambda: setattr(sc.integrator(), "step_size", 0.03)] if quadrature == "riemann" else []),
        lambda: (params.__setitem__(key, owned_tensor(data[::-1])), params.update()),
        lambda: (params.__setitem__("sensor.to_world", camera(2.5)), params.update()),
    ]
    images = []
    for i, change in enumerate(changes):
        change()
        img = fr.render(seed=i)
        assert_same(img, fr.traced(seed=i))
        assert_same(img, mi.render(sc, seed=i))
        images.append(np.array(img))
    # every change changed the image (the replay read the new inputs) ...
    for k in range(2, len(images)):
        assert not np.array_equal(images[k], images[k - 1]), f"change {k} left the frozen image unchanged"
    # ... and none of them recorded anew
    assert fr.n_recordings <= 2


def test_a_new_layout_records_anew_and_is_still_exact():
    """A film of another size changes the kernels' widths: Dr.Jit records again (no stale
    replay)."""
    sc = scene(jitter=False)
    fr = FrozenRenderer(sc)
    for _ in range(3):
        fr.render()
    before = fr.n_recordings
    params = mi.traverse(sc)
    params["sensor.film.size"] = mi.ScalarVector2u(16, 12)
    params.update()
    img = fr.render()
    assert fr.n_recordings > before
    assert img.shape[:2] == (12, 16)
    assert_same(img, fr.traced())


def test_frozen_renderer_refuses_other_integrators():
    sc = mi.load_dict({"type": "scene", "integrator": {"type": "path"},
                       "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    with pytest.raises(TypeError, match="integrator must be 'dvr'"):
        FrozenRenderer(sc)


def test_frame_inputs_worked_example_and_order():
    x = mi.Float(1, 2)
    leaves = frame_inputs({"b": [x, np.zeros(3)], "a": 1.5})
    assert leaves[0] == 2 and leaves[1:3] == ["a", 1.5] and leaves[3] == "b"
    assert leaves[4] == 2 and leaves[5] is x and len(leaves) == 6      # the numpy array is left out
    # a Dr.Jit structure contributes its fields; an object is visited once
    t = mi.Transform4f()
    leaves = frame_inputs([t, t])
    assert sum(dr.is_jit_v(v) for v in leaves) == 2        # matrix and inverse transpose, once
