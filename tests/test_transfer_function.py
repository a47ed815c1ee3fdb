"""Transfer functions: parsing (inline, our JSON, ParaView presets), exact lookup, table."""
import json

import numpy as np
import pytest

from dvr_mi.classification.transfer_function import (MAX_OPACITY, TransferFunctionError, from_dict,
                                      load_transfer_function, parse_inline)


def test_inline_piecewise_linear_and_clamped():
    tf = parse_inline("0 0 0 0 0; 1 1 0.5 0 4;\n 3 0 0 1 2")
    rgb, s = tf.evaluate(np.array([-5.0, 0.25, 1.0, 2.0, 9.0]))
    np.testing.assert_allclose(s, [0, 1, 4, 3, 2])
    np.testing.assert_allclose(rgb[1], [0.25, 0.125, 0])
    np.testing.assert_allclose(rgb[3], [0.5, 0.25, 0.5])
    np.testing.assert_allclose(rgb[4], [0, 0, 1])
    assert tf.max_sigma == 4 and tf.x_range == (0, 3)


def test_zero_width_step_and_single_point():
    tf = parse_inline("0 0 0 0 0; 0.5 0 0 0 0; 0.5 1 1 1 10; 1 1 1 1 10")
    assert tf.evaluate(np.array([0.49]))[1][0] == 0 and tf.evaluate(np.array([0.51]))[1][0] == 10
    single = parse_inline("7 0.2 0.3 0.4 1.5")
    rgb, s = single.evaluate(np.array([-1.0, 100.0]))
    assert np.all(s == 1.5) and np.allclose(rgb, [0.2, 0.3, 0.4])


def test_table_exact_when_points_on_a_grid():
    tf = parse_inline("0 0 0 0 0; 0.45 0 0 0 1; 0.5 1 1 1 40; 0.55 0 0 0 1; 1 0 0 0 0")
    n = tf.table_size(4096)
    assert n >= 4096 and (n - 1) % 20 == 0
    assert tf.table_error(n) < 1e-12
    assert tf.table_error(4096) > 1e-4          # the plain table smears the peak


def test_table_size_falls_back_for_irrational_points():
    tf = parse_inline(f"0 0 0 0 0; {np.pi / 4} 1 1 1 1; 1 0 0 0 0")
    assert tf.table_size(4096) == 4096
    assert tf.table_error(4096) < 1e-3


def test_our_json_formats(tmp_path):
    doc = {"format": "dvr-mi/transfer-function", "points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 2]]}
    p = tmp_path / "tf.json"
    p.write_text(json.dumps(doc))
    tf = load_transfer_function(str(p))
    assert tf.evaluate(np.array([0.5]))[1][0] == pytest.approx(1.0)
    split = from_dict({"color": [[0, 1, 0, 0], [2, 0, 0, 1]], "extinction": [[0, 0], [1, 3]]})
    rgb, s = split.evaluate(np.array([1.0]))
    assert s[0] == 3 and np.allclose(rgb[0], [0.5, 0, 0.5])
    srgb = from_dict({"points": [[0, 0.5, 0.5, 0.5, 1]], "color_space": "srgb"})
    assert srgb.color_rgb[0, 0] == pytest.approx(0.21404114, rel=1e-6)    # sRGB 0.5 -> linear


def test_paraview_preset_conversion():
    """ParaView: RGBPoints in sRGB, opacity per unit distance -> sigma = -ln(1 - a) / unit."""
    preset = [{"Name": "test", "ColorSpace": "RGB",
               "RGBPoints": [0.0, 0.0, 0.0, 0.0, 10.0, 1.0, 0.5, 0.0],
               "Points": [0.0, 0.0, 0.5, 0.0, 10.0, 0.8, 0.5, 0.0]}]
    tf = from_dict(preset, opacity_unit_distance=2.0)
    rgb, s = tf.evaluate(np.array([10.0, 5.0]))
    assert s[0] == pytest.approx(-np.log(0.2) / 2.0)
    assert s[1] == pytest.approx(-np.log(1 - 0.4) / 2.0)      # opacity interpolated, then converted
    assert rgb[0, 1] == pytest.approx(0.21404114, rel=1e-6)
    opaque = from_dict({"RGBPoints": [0, 1, 1, 1], "Points": [0, 1.0, 0.5, 0.0]})
    assert opaque.sigma[0] == pytest.approx(-np.log1p(-MAX_OPACITY))


def test_paraview_midpoint():
    tf = from_dict({"RGBPoints": [0, 1, 1, 1, 1, 1, 1, 1], "Points": [0, 0.0, 0.25, 0, 1, 1.0, 0.5, 0]})
    # midpoint 0.25: opacity reaches the mean (0.5) at x = 0.25
    assert tf.evaluate(np.array([0.25]))[1][0] == pytest.approx(-np.log(0.5))


def test_paraview_lab_colour_space_uses_colour_science():
    tf = from_dict({"ColorSpace": "Lab", "RGBPoints": [0, 0, 0, 1, 1, 1, 0, 0]})
    rgb, _ = tf.evaluate(np.array([0.0, 1.0, 0.5]))
    np.testing.assert_allclose(rgb[0], [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(rgb[1], [1, 0, 0], atol=1e-3)
    assert not np.allclose(rgb[2], [0.5, 0, 0.5], atol=0.05)     # not an RGB blend


@pytest.mark.parametrize("doc,message", [
    ({"points": [[0, 1, 1]]}, r"'points' must hold rows of 5 numbers"),
    ({"points": "abc"}, r"'points' must be a list of numeric rows of 5|must hold rows of 5"),
    ({"colour": []}, r"expected 'points'"),
    ({"RGBPoints": [0, 1, 1, 1], "Points": [0, 1.5, 0.5, 0]}, r"opacity values in 'Points' must lie in \[0, 1\]"),
    ({"RGBPoints": [0, 1, 1, 1], "Points": [0, 1, 0.5, 0.3]}, r"sharpness != 0 are not supported"),
    ({"RGBPoints": [0, 1, 1, 1], "ColorSpace": "Wavy"}, r"ColorSpace 'Wavy' is not supported"),
    ([1, 2], r"a list must hold exactly one ParaView preset object"),
    ({"points": [[0, 0, 0, 0, 0]], "color_space": "hsv"}, r"'color_space' is 'hsv'; allowed: 'linear', 'srgb'"),
])
def test_json_errors(doc, message):
    with pytest.raises(TransferFunctionError, match=message):
        from_dict(doc)


def test_unreadable_json_file(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(TransferFunctionError, match=r"file '.*bad.json' is not readable JSON"):
        load_transfer_function(str(p))
    with pytest.raises(TransferFunctionError, match="empty string"):
        parse_inline(" ; ")


def test_compiled_form_worked_numbers():
    """compile_transfer_function's docstring: control points on halves give 5 entries in 8
    texels; the extinction reaches within one entry of both ends, so no support bound; texel
    centres put data value s at 0.5 s + 0.0625."""
    from dvr_mi.classification.transfer_function import compile_transfer_function
    c = compile_transfer_function(parse_inline("0 0 0 0 0; 0.5 1 1 1 1; 1 0 0 0 0"), 4)
    assert (c.entries, c.texels, c.x_range, c.max_sigma) == (5, 8, (0.0, 1.0), 1.0)
    assert c.support == (-np.inf, np.inf)
    assert c.texture_coordinate() == (0.5, 0.0625)
    # every texel blends two neighbouring control points; the tail repeats the last entry
    assert c.lower.tolist() == [0, 0, 1, 1, 1, 1, 1, 1] and c.upper.tolist() == [1, 1, 2, 2, 2, 2, 2, 2]
    assert c.weight.tolist() == [0.0, 0.5, 0.0, 0.5, 1.0, 1.0, 1.0, 1.0]


def test_knot_support_is_where_the_extinction_may_be_non_zero():
    import math
    from dvr_mi.classification.transfer_function import knot_support
    assert knot_support([0, 1, 2, 3], [0, 0, 2, 0]) == (1.0, 3.0)
    assert knot_support([0, 1, 2], [1, 0, 0]) == (-math.inf, 1.0)
    assert knot_support([0, 1], [0, 0]) == (math.inf, -math.inf)


def test_zero_runs_are_where_the_extinction_is_exactly_zero():
    import math
    from dvr_mi.classification.transfer_function import zero_runs
    assert zero_runs([0, 1, 2, 3], [0, 0, 2, 0]) == [(-math.inf, 1.0), (3.0, math.inf)]
    assert zero_runs([0, 1, 2], [1, 0, 1]) == [(1.0, 1.0)]
    assert zero_runs([0, 1, 2, 3, 4], [1, 0, 0, 0, 1]) == [(1.0, 3.0)]
    assert zero_runs([0, 1], [0, 0]) == [(-math.inf, math.inf)]
    assert zero_runs([0, 1], [1, 1]) == []
    # the CT scene's bone function: air and soft tissue are transparent, the skin band is not
    assert zero_runs([-1024, -600, -350, -150, 200, 450], [0, 0, 0.03, 0, 0, 0.3]) == \
        [(-math.inf, -600.0), (-150.0, 200.0)]
