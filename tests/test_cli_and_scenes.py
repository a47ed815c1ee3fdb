"""The dvr-mi CLI and the scene files in scenes/."""
import os
import subprocess
import sys

import numpy as np
import pytest
import mitsuba as mi

from conftest import CT_HEAD, emission_absorption, inside_mask, scene_path

ROOT = os.path.join(os.path.dirname(__file__), "..")


def cli(*args):
    return subprocess.run([sys.executable, "-m", "dvr_mi.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_render_writes_exr_and_png_with_defines(tmp_path):
    exr, png = str(tmp_path / "cube.exr"), str(tmp_path / "cube.png")
    r = cli("render", scene_path("constant_cube.xml"), "-o", exr, "-o", png,
            "-D", "sigma=2.5", "-D", "res=24")
    assert r.returncode == 0, r.stderr
    assert "render" in r.stdout and " s " in r.stdout
    img = np.array(mi.Bitmap(exr), dtype=np.float64)
    assert img.shape == (24, 24, 3)
    ref = emission_absorption(0.8, 2.5, 2.0, 0.5)
    assert np.abs(img[inside_mask(24)] / ref - 1).max() < 1e-4
    png_img = np.array(mi.Bitmap(png))
    assert png_img.dtype == np.uint8 and png_img.shape == (24, 24, 3)
    # sRGB encoding of the linear value (8 bit): 0.5 background -> 188
    assert abs(int(png_img[0, 0, 0]) - 188) <= 1


def test_render_errors_are_clear_and_leave_no_file(tmp_path):
    out = str(tmp_path / "x.png")
    r = cli("render", "missing.xml", "-o", out)
    assert r.returncode != 0 and "scene file 'missing.xml' not found" in r.stderr
    r = cli("render", scene_path("constant_cube.xml"), "-o", str(tmp_path / "x.jpg"))
    assert r.returncode != 0 and "unsupported extension '.jpg'; use .exr or .png" in r.stderr
    r = cli("render", scene_path("constant_cube.xml"), "-o", out, "-D", "sigma")
    assert r.returncode != 0 and "-D expects key=value" in r.stderr
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><integrator type="dvr"><float name="step_size" value="-1"/></integrator></scene>')
    r = cli("render", str(bad), "-o", out)
    assert r.returncode != 0 and "integrator plugin 'dvr': parameter 'step_size' must be > 0.0, got -1.0" in r.stderr
    assert os.listdir(tmp_path) == ["bad.xml"]


CUBE = ('<shape type="cube"><bsdf type="null"/><medium type="tfmedium" name="interior">'
        '<string name="filename" value="marschner-lobb:8"/>{}</medium></shape>')
ONE_LINE_ERRORS = {
    "misspelt tfmedium parameter": (
        '<integrator type="dvr"/>' + CUBE.format('<string name="transfer_function" value="0 1 1 1 1"/>'
                                                 '<float name="scal" value="2"/>'),
        "bad.xml:1:", "medium plugin 'tfmedium': unknown parameter 'scal' (did you mean 'scale'?)"),
    "misspelt dvr parameter": (
        '<integrator type="dvr"><float name="step_szie" value="0.1"/></integrator>',
        "bad.xml:1:", "integrator plugin 'dvr': unknown parameter 'step_szie' (did you mean 'step_size'?)"),
    "bad transfer function": (
        '<integrator type="dvr"/>' + CUBE.format('<string name="transfer_function" value="0 1 1"/>'),
        "bad.xml:1:", "medium plugin 'tfmedium': parameter 'transfer_function'"),
    "error while rendering": (
        '<integrator type="dvr"><float name="step_size" value="1e-9"/></integrator><sensor type="perspective"/>'
        + CUBE.format('<string name="transfer_function" value="0 1 1 1 1"/>'),
        "bad.xml: ", "dvr: parameter 'step_size' = 1e-09 needs up to"),
    "C++ plugin": (
        '<integrator type="volpath"><float name="step_size" value="0.1"/></integrator>',
        "bad.xml:1:", 'Found 1 unreferenced property in integrator plugin of type "volpath"'),
}


@pytest.mark.parametrize("case", ONE_LINE_ERRORS)
def test_render_errors_are_one_line(tmp_path, case):
    """A Python plugin's error reaches the user as one line: scene file and XML line, plugin,
    and the plugin's own message; Mitsuba's embedded traceback only with --verbose."""
    body, where, message = ONE_LINE_ERRORS[case]
    bad = tmp_path / "bad.xml"
    bad.write_text(f'<scene version="3.0.0">{body}</scene>')
    r = cli("render", str(bad), "-o", str(tmp_path / "x.png"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("dvr-mi: ") and where in lines[0] and message in lines[0], lines[0]
    assert "Traceback" not in r.stderr and "parser.cpp" not in r.stderr
    verbose = cli("render", str(bad), "-o", str(tmp_path / "x.png"), "--verbose")
    assert verbose.returncode == 1 and "Traceback" in verbose.stderr and message in verbose.stderr
    assert os.listdir(tmp_path) == ["bad.xml"]


@pytest.mark.parametrize("name", ["demo.xml", "marschner_lobb.xml", "constant_sphere.xml"])
def test_scenes_render_finite(name):
    scene = mi.load_file(scene_path(name), res="16", **({"spp": "1", "n": "16"} if "sphere" not in name else {}))
    img = np.array(mi.render(scene))
    assert np.all(np.isfinite(img)) and img.std() > 1e-3


def test_marschner_lobb_scene_renders_under_volpath_and_dvr_agree():
    """Absorption-only tfmedium: volpath (Monte Carlo, delta tracking) and dvr (fine steps) both
    estimate bg x exp(-tau). Image means agree within volpath's noise (5 standard errors)."""
    defines = {"res": "24", "n": "32", "spp": "64"}
    vp = np.array(mi.render(mi.load_file(scene_path("marschner_lobb.xml"), integrator="volpath", **defines)), dtype=np.float64)
    dv = np.array(mi.render(mi.load_file(scene_path("marschner_lobb.xml"), **defines)), dtype=np.float64)
    assert np.all(np.isfinite(vp)) and vp.std() > 1e-2
    # per-pixel volpath variance is at most mean * (bg - mean) for a binary-like estimator
    se = np.sqrt(np.mean(vp * (1.0 - vp).clip(0)) / (64 * vp[..., 0].size))
    assert abs(vp.mean() - dv.mean()) < 5 * se + 1e-3


@pytest.mark.needs_data(CT_HEAD)
def test_ct_head_scene():
    img = np.array(mi.render(mi.load_file(scene_path("ct_head.xml"), res="32", spp="1")))
    assert np.all(np.isfinite(img))
    centre, corner = img[12:20, 12:20].mean(), img[:3, :3].mean()
    assert centre > 0.3 and corner == pytest.approx(0.02, abs=1e-4)   # bone in the middle, background


def test_prbvolpath_renders_a_tfmedium_scene_too():
    """Mitsuba's Python prbvolpath integrator on the same absorption-only tfmedium scene agrees
    with dvr on the image mean (within 5 standard errors of its noise)."""
    defines = {"res": "16", "n": "16", "spp": "64"}
    pv = np.array(mi.render(mi.load_file(scene_path("marschner_lobb.xml"), integrator="prbvolpath", **defines)),
                  dtype=np.float64)
    dv = np.array(mi.render(mi.load_file(scene_path("marschner_lobb.xml"), **defines)), dtype=np.float64)
    se = np.sqrt(np.mean(pv * (1.0 - pv).clip(0)) / (64 * pv[..., 0].size))
    assert np.all(np.isfinite(pv)) and abs(pv.mean() - dv.mean()) < 5 * se + 1e-3
