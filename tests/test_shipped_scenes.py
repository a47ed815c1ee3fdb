"""What a user runs: every scene in scenes/ in every CLI mode (render, --bricks, --orbit, --sweep),
from the checkout's root and from another folder, through the `dvr-mi` command itself.

The Dask modes run on one 2-worker cluster started here and reached with --scheduler (what a
user does with a running cluster; the LocalCluster default is tested in test_distributed.py).
Each image is compared with an independent render of the same file in this process
(``mi.load_file``): single renders bit for bit, bricked renders (4 bricks, 1 spp) to float32
round-off against a single render without early termination (bricks composite exactly and do
not terminate early) and, background corners included, to 1e-4 against the default single render,
orbit frames (against ``orbit_camera``, whose turn is tested in test_distributed.py) and sweep
frames bit for bit."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import mitsuba as mi

from conftest import float32_rtol
from dvr_mi.render.camera import orbit_angles, orbit_camera
from dvr_mi.distributed.cluster import dask_client

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
SCENES = sorted(f for f in os.listdir(os.path.join(ROOT, "scenes")) if f.endswith(".xml"))
SMALL = {"res": "24", "spp": "1", "n": "24"}           # fast versions of the scenes' own defaults


def defaults(scene):
    root = ET.parse(os.path.join(ROOT, "scenes", scene)).getroot()
    return {d.get("name"): d.get("value") for d in root.iter("default")}


def small(scene):
    return {k: v for k, v in SMALL.items() if k in defaults(scene)}


def dvr_mi(args, cwd):
    run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", *args], cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return run


def flags(defines):
    return [x for k, v in defines.items() for x in ("-D", f"{k}={v}")]


def image(path):
    return np.array(mi.Bitmap(str(path)), np.float64)[..., :3]


def ray_samples(scene, **defines):
    """Samples along the longest ray through the scene's media at the integrator's default step:
    the diagonal of the media's box over that step (what :func:`conftest.float32_rtol` counts)."""
    from dvr_mi.media.scene_media import SceneMedia
    loaded = mi.load_file(os.path.join(ROOT, "scenes", scene), **defines)
    box = mi.ScalarBoundingBox3f()
    for shape in loaded.shapes():
        if shape.interior_medium() is not None:
            box.expand(shape.bbox())
    return int(np.ceil(np.linalg.norm(np.array(box.max) - np.array(box.min)) / SceneMedia(loaded).default_step()))


def single(scene, termination=None, **defines):
    s = mi.load_file(os.path.join(ROOT, "scenes", scene), **defines)
    if termination is not None:
        s.integrator().termination = termination
    return np.array(mi.render(s), np.float64)[..., :3]


@pytest.fixture(scope="module")
def scheduler():
    with dask_client(workers=2) as client:
        yield client.scheduler.address


@pytest.fixture(params=["root", "elsewhere"])
def where(request, tmp_path):
    """(working directory, the scene folder as a user there names it)."""
    if request.param == "root":
        return ROOT, "scenes"
    folder = tmp_path / "work"
    folder.mkdir()
    return str(folder), os.path.relpath(os.path.join(ROOT, "scenes"), folder)


@pytest.mark.parametrize("scene", SCENES)
def test_render(scene, where, tmp_path):
    cwd, scenes = where
    out = tmp_path / "single.exr"
    dvr_mi([os.path.join(scenes, scene), "-o", str(out), *flags(small(scene))], cwd)
    assert np.array_equal(image(out), single(scene, **small(scene)))


@pytest.mark.parametrize("scene", SCENES)
def test_bricks_equal_single(scene, where, tmp_path, scheduler):
    cwd, scenes = where
    out = tmp_path / "bricked.exr"
    dvr_mi([os.path.join(scenes, scene), "-o", str(out), "--bricks", "4", "--scheduler", scheduler,
            *flags(small(scene))], cwd)
    bricked, ref = image(out), single(scene, **small(scene))
    exact = single(scene, termination=1.0, **small(scene))
    scale = max(1.0, float(ref.max()))
    # the composite is exact: the same samples in another grouping, float32's bound of them
    assert np.abs(bricked - exact).max() <= float32_rtol(ray_samples(scene, **small(scene))) * scale
    for corner in ((0, 0), (0, -1), (-1, 0), (-1, -1)):           # the background, where it is seen
        assert np.abs(bricked[corner] - ref[corner]).max() <= 1e-4, (corner, bricked[corner], ref[corner])
    # early termination at opacity 0.999 leaves out at most 1e-3 of what lies behind
    assert np.abs(bricked - ref).max() <= 1e-3 * scale


@pytest.mark.parametrize("scene", SCENES)
def test_orbit_and_sweep(scene, where, tmp_path, scheduler):
    cwd, scenes = where
    d = small(scene)
    out = tmp_path / "orbit.exr"
    dvr_mi([os.path.join(scenes, scene), "-o", str(out), "--orbit", "2", "--scheduler", scheduler, *flags(d)], cwd)
    assert (tmp_path / "orbit.gif").exists()
    for i, angle in enumerate(orbit_angles(2)):                  # frame 0: the scene's own camera
        s = mi.load_file(os.path.join(ROOT, "scenes", scene), **d)
        orbit_camera(s, angle)
        assert np.array_equal(image(tmp_path / f"orbit_{i:04d}.exr"), np.array(mi.render(s), np.float64)[..., :3])
    sweep = tmp_path / "sweep.exr"
    rest = {k: v for k, v in d.items() if k != "res"}
    dvr_mi([os.path.join(scenes, scene), "-o", str(sweep), "--sweep", "res=16,20", "--scheduler", scheduler,
            *flags(rest)], cwd)
    for res in ("16", "20"):                                     # each frame named by its value
        assert np.array_equal(image(tmp_path / f"sweep_res-{res}.exr"), single(scene, **rest, res=res))


@pytest.mark.parametrize("define, modes", [
    ("zz=1", ([], ["--bricks", "4"])),                   # refused by the coordinator, before any task
    ("shading=bogus", ([], ["--bricks", "4"], ["--orbit", "2"], ["--sweep", "spp=1,2"])),   # in the workers
    ("volume=/nonexistent.nii", ([], ["--bricks", "4"], ["--orbit", "2"], ["--sweep", "spp=1,2"]))],
    ids=["unused define", "bad parameter", "missing volume file"])
def test_every_mode_reports_an_error_as_the_single_render_does(define, modes, tmp_path, scheduler):
    """The same one line (file, XML line and column, plugin, message) in every mode, no traceback
    from a worker, and no output file."""
    args = [os.path.join("scenes", "ct_head.xml"), "-o", str(tmp_path / "x.png"), "-D", "res=16", "-D", define]
    lines = []
    for mode in modes:
        run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", *args, *mode,
                              *(["--scheduler", scheduler] if mode else [])], cwd=ROOT,
                             capture_output=True, text=True, timeout=300)
        assert run.returncode != 0
        assert len(run.stderr.strip().splitlines()) == 1, run.stderr
        lines.append(run.stderr.strip())
    assert len(set(lines)) == 1, lines
    assert lines[0].startswith("dvr-mi: scenes/ct_head.xml") and not os.listdir(tmp_path)
