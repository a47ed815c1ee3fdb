"""Every bad parameter of dvr and tfmedium gets a message naming it and what is allowed."""
import re

import numpy as np
import pytest
import mitsuba as mi

from conftest import constant_grid, error_text


def load_error(d):
    with pytest.raises(Exception) as e:
        mi.load_dict(d)
    return error_text(e.value)


@pytest.mark.parametrize("params,message", [
    ({"step_size": "abc"}, r"dvr: parameter 'step_size' must be a number, got string 'abc'"),
    ({"step_size": -0.1}, r"dvr: parameter 'step_size' must be > 0.0, got -0.1"),
    ({"step_size": 0.0}, r"dvr: parameter 'step_size' must be > 0.0, got 0.0"),
    ({"compositing": "over"}, r"dvr: parameter 'compositing' is 'over'; allowed values: 'front_to_back', 'back_to_front'"),
    ({"compositing": "front_to_bak"}, r"is 'front_to_bak' \(did you mean 'front_to_back'\?\)"),
    ({"compositing": 3}, r"dvr: parameter 'compositing' must be a string, got integer 3"),
    ({"shading": "phong2"}, r"dvr: parameter 'shading' is 'phong2' \(did you mean 'phong'\?\); allowed values: 'emission', 'phong'"),
    ({"gradient": "sobel"}, r"dvr: parameter 'gradient' is 'sobel'; allowed values: 'precomputed', 'on_the_fly'"),
    ({"ambient": "white"}, r"dvr: parameter 'ambient' must be a number or an rgb colour, got string 'white'"),
    ({"ambient": -1.0}, r"dvr: parameter 'ambient' must be finite and >= 0.0, got \[-1.0\]"),
    ({"shininess": -2.0}, r"dvr: parameter 'shininess' must be >= 0.0, got -2.0"),
    ({"gradient_opacity": "0 1; 1"}, r"dvr: parameter 'gradient_opacity' must be 'g f; g f; ...'"),
    ({"gradient_opacity": "0 1; 1 2"}, r"factors in \[0, 1\]"),
    ({"termination": 1.5}, r"dvr: parameter 'termination' must be > 0.0 and <= 1.0, got 1.5"),
    ({"termination": 0.0}, r"dvr: parameter 'termination' must be > 0.0 and <= 1.0, got 0.0"),
    ({"jitter": "yes"}, r"dvr: parameter 'jitter' must be a boolean \(true or false\), got string 'yes'"),
    ({"jitter": 1}, r"dvr: parameter 'jitter' must be a boolean"),
    ({"max_steps": 0}, r"dvr: parameter 'max_steps' must be an integer in \[1, 2147483648\], got 0"),
    ({"max_steps": 2.5}, r"dvr: parameter 'max_steps' must be an integer, got float 2.5"),
    ({"brick_aovs": True, "compositing": "back_to_front"},
     r"dvr: parameter 'brick_aovs' needs compositing 'front_to_back'"),
    ({"step_szie": 0.1}, r"dvr: unknown parameter 'step_szie' \(did you mean 'step_size'\?\); known parameters: .*compositing"),
])
def test_dvr_bad_parameters(params, message):
    assert re.search(message, load_error({"type": "dvr", **params}))


def test_dvr_bad_parameter_in_xml():
    xml = '<integrator version="3.0.0" type="dvr"><string name="step_size" value="fast"/></integrator>'
    with pytest.raises(Exception) as e:
        mi.load_string(xml)
    assert "dvr: parameter 'step_size' must be a number, got string 'fast'" in error_text(e.value)


def test_dvr_good_parameters_are_read():
    integ = mi.load_dict({"type": "dvr", "step_size": 0.01, "compositing": "back_to_front",
                          "termination": 0.9, "jitter": False, "background": False,
                          "max_steps": 1000, "max_segments": 8, "max_depth": 3})
    assert (integ.step_size, integ.compositing, integ.termination, integ.jitter, integ.background,
            integ.max_steps, integ.max_segments) == (0.01, "back_to_front", 0.9, False, False, 1000, 8)


def tfm(**kw):
    d = {"type": "tfmedium", "data": constant_grid(0.5), "transfer_function": "0 1 1 1 1"}
    d.update(kw)
    return {k: v for k, v in d.items() if v is not None}


@pytest.mark.parametrize("params,message", [
    ({"transfer_function": None}, r"tfmedium: parameter 'transfer_function' is required"),
    ({"data": None}, r"tfmedium: parameter 'data' or 'filename' must be given, exactly one"),
    ({"filename": "marschner-lobb:8"}, r"exactly one of them"),
    ({"scale": -1.0}, r"tfmedium: parameter 'scale' must be >= 0.0, got -1.0"),
    ({"scale": "big"}, r"tfmedium: parameter 'scale' must be a number"),
    ({"lut_size": 1}, r"tfmedium: parameter 'lut_size' must be an integer in \[2, 1048576\], got 1"),
    ({"transfer_function": "0 1 1 1"}, r"tfmedium: parameter 'transfer_function': .*control point 1 \('0 1 1 1'\) has 4 values; each point needs 5: x r g b a"),
    ({"transfer_function": "1 1 1 1 1; 0 0 0 0 0"}, r"must be sorted by x.*point 2 has x=0 after x=1"),
    ({"transfer_function": "0 1 1 1 -2"}, r"extinction \(opacity\) must be finite and >= 0, got -2"),
    ({"transfer_function": "0 1 1 2 1"}, r"colour values must be linear RGB in \[0, 1\]"),
    ({"transfer_function": "0 a b c d"}, r"control point 1 \('0 a b c d'\) is not numeric"),
    ({"transfer_function": "missing.json"}, r"transfer function file 'missing.json' not found"),
    ({"trasnfer_function": "x"}, r"tfmedium: unknown parameter 'trasnfer_function' \(did you mean 'transfer_function'\?\)"),
    ({"to_world": mi.ScalarTransform4f().scale(2)}, r"tfmedium: parameter 'to_world' applies to 'filename' volumes only"),
])
def test_tfmedium_bad_parameters(params, message):
    assert re.search(message, load_error(tfm(**params)))


def test_tfmedium_multichannel_data_refused():
    grid = {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 2, 2, 3), np.float32))}
    assert "tfmedium: parameter 'data' must have 1 channel (a scalar field), got 3" in load_error(tfm(data=grid))


def test_tfmedium_data_must_be_a_volume():
    msg = load_error(tfm(data={"type": "constant", "value": 1.0}) | {"data": "abc"})
    assert "tfmedium: parameter 'data' must be a nested volume (e.g. gridvolume), got string 'abc'" in msg


def test_tfmedium_bad_files():
    assert re.search(r"tfmedium: parameter 'filename': volume file 'nope.npy' not found",
                     load_error(tfm(data=None, filename="nope.npy")))
    assert re.search(r"unknown extension; supported: .vol, .npy",
                     load_error(tfm(data=None, filename="volume.raw")))


def test_zero_resolution_film_is_a_clear_error():
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 0, "height": 0}}})
    with pytest.raises(Exception) as e:
        mi.render(scene)
    assert "dvr: the film is 0x0 pixels; width and height must be >= 1" in error_text(e.value)


def test_bad_heterogeneous_extinction_is_treated_as_empty_with_a_warning():
    dens = np.full((4, 4, 4), 1.0, np.float32)
    dens[0, 0, 0], dens[1, 1, 1], dens[2, 2, 2] = np.nan, -5.0, np.inf
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                                     "to_world": mi.ScalarTransform4f().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])},
                          "env": {"type": "constant", "radiance": 1.0},
                          "cube": {"type": "cube", "bsdf": {"type": "null"},
                                   "interior": {"type": "heterogeneous", "albedo": 0.5,
                                                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(dens[..., None]),
                                                            "filter_type": "nearest",
                                                            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}}}})
    with pytest.warns(RuntimeWarning, match=r"dvr: 3 of 64 voxels of a heterogeneous medium's sigma_t are NaN, infinite or negative"):
        img = np.array(mi.render(scene))
    assert np.all(np.isfinite(img)) and np.all((img >= 0) & (img <= 1 + 1e-6))
