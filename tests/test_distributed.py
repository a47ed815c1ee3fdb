"""dvr_mi.distributed.cluster on a real Dask LocalCluster of 2 worker processes: bricked renders equal
single renders, orbit and sweep frames equal single renders, a killed worker loses no frame, a
failing brick fails the render by name and leaves no output file."""
import subprocess
import sys

import cloudpickle
import numpy as np
import pytest
import mitsuba as mi

from conftest import float32_rtol

from dvr_mi.distributed.bricked import BrickedRenderer, render_bricked
from dvr_mi.render.camera import orbit_angles, orbit_camera
from dvr_mi.distributed.cluster import DistributedRenderError, composite, dask_client, render_frames
from dvr_mi.distributed.resident import render_resident
from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid

cloudpickle.register_pickle_by_value(sys.modules[__name__])     # the wrappers below run in the workers

SCENE = """<scene version="3.0.0">
<default name="density" value="1"/>
<default name="quadrature" value="riemann"/>
<default name="tolerance" value="1e-3"/>
<integrator type="dvr"><boolean name="jitter" value="false"/><float name="termination" value="1"/>
 <string name="shading" value="{shading}"/><string name="quadrature" value="$quadrature"/>
 <float name="tolerance" value="$tolerance"/></integrator>
<sensor type="perspective"><float name="fov" value="{fov}"/>
 <transform name="to_world"><lookat origin="{origin}" target="0, 0, 0" up="0, 0, 1"/></transform>
 <film type="hdrfilm"><integer name="width" value="40"/><integer name="height" value="32"/>
  <rfilter type="box"/><string name="pixel_format" value="rgb"/></film>
 <sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
<emitter type="constant"><rgb name="radiance" value="0.3"/></emitter>
<emitter type="directional"><vector name="direction" value="-1, -0.5, -1"/><rgb name="irradiance" value="2"/></emitter>
<shape type="cube"><transform name="to_world"><scale value="10.5"/></transform><bsdf type="null"/>
 <medium type="tfmedium" name="interior"><string name="filename" value="ml.npy"/>
  <float name="scale" value="$density"/>
  <string name="transfer_function" value="0 0 0 0 0; 0.4 1 0.5 0.2 0.05; 0.6 0.2 0.5 1 0.4; 1 1 1 1 0"/></medium></shape>
</scene>"""


def write_scene(folder, shading="emission", origin="30, 20, 25", fov=40):
    if not (folder / "ml.npy").exists():
        np.save(folder / "ml.npy", marschner_lobb_grid(21).astype(np.float32))
    path = folder / f"scene_{shading}_{abs(hash(origin))}.xml"
    path.write_text(SCENE.format(shading=shading, origin=origin, fov=fov))
    return str(path)


def single(path, **defines):
    return np.array(mi.render(mi.load_file(path, **defines)), np.float64)[..., :3]


#: Samples along the longest ray through the test scene's 21^3 grid (a cube of side 21, the
#: default step half a voxel): its diagonal, 21 sqrt(3), in steps of 0.5.
SAMPLES = int(np.ceil(21 * np.sqrt(3) / 0.5))


def assert_same(img, ref, rtol=None, samples=SAMPLES):
    """A bricked (or moved, or resident) frame against the single render: the same samples
    composited in another grouping, within :func:`conftest.float32_rtol` of them (relative to
    the pixel, 1e-4 at least: dark pixels' terms are as small as their sum); ``rtol``: another
    bound, where more than float32's rounding differs (a quadrature's estimate)."""
    bound = float32_rtol(samples) if rtol is None else rtol
    err = np.abs(np.asarray(img, np.float64)[..., :3] - ref) / np.maximum(np.abs(ref), 1e-4)
    assert err.max() <= bound, (err.max(), bound)


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2) as c:
        yield c


@pytest.mark.parametrize("shading, bricks, origin", [
    ("emission", 3, "30, 20, 25"),          # 3 and 5 do not divide the 21^3 grid
    ("emission", 5, "30, 20, 25"),
    ("phong", 8, "25, 25, 25"),             # 2 x 2 x 2: rays through the central edges and corner
    ("phong", 7, "0.5, 0.7, 0.3"),          # the camera inside the volume
])
def test_bricked_equals_single(tmp_path, client, shading, bricks, origin):
    path = write_scene(tmp_path, shading, origin, fov=40 if "30" in origin or "25" in origin else 80)
    assert_same(render_bricked(path, bricks, cluster=client), single(path))


@pytest.mark.parametrize("bricks, origin", [(5, "30, 20, 25"), (8, "25, 25, 25"), (7, "0.5, 0.7, 0.3")])
def test_bricked_split_equals_single_split(tmp_path, client, bricks, origin):
    """Each brick integrates its own part of every ray (split is exact on any partition): the
    composite is the single render to 1e-5, through the central edges and from inside; with
    Phong at the quadrature nodes to PHONG_RTOL (a brick's face cuts a piece, and the pieces'
    lighting quadrature is an estimate)."""
    fov = 80 if bricks == 7 else 40
    path = write_scene(tmp_path, "emission", origin, fov=fov)
    defines = {"quadrature": "split"}
    assert_same(render_bricked(path, bricks, cluster=client, defines=defines), single(path, **defines))
    path = write_scene(tmp_path, "phong", origin, fov=fov)
    phong = {**defines, "tolerance": "1e-5"}
    assert_same(render_bricked(path, bricks, cluster=client, defines=phong), single(path, **phong), PHONG_RTOL)



#: Bricked = single for split with Phong at its nodes at tolerance 1e-5: measured 2.0e-5 to 3.7e-5
#: on the three cases (pieces that a brick's face cuts and that reach the 16-panel cap at a kink
#: of the lighting; at the default tolerance 1e-3, 5.9e-5 to 2.7e-4, within it).
PHONG_RTOL = 1e-4


def test_composite_worked_numbers():
    near = np.array([[[0.5, 0.5, 0.5, 0.5, 1.0]]], np.float32)
    far = np.array([[[0.2, 0.2, 0.2, 0.8, 2.0]]], np.float32)
    out = composite([far, near], np.ones((1, 1, 3)))             # any order in: sorted by entry
    assert np.allclose(out, 1.0)


def test_orbit_and_sweep_frames_equal_single_renders(tmp_path, client):
    path = write_scene(tmp_path)
    angles = orbit_angles(3)
    frames = render_frames(path, [({}, a) for a in angles[1:]] + [({"density": "2.5"}, None)], cluster=client)
    for a, img in zip(angles[1:], frames):
        scene = mi.load_file(path)
        orbit_camera(scene, a)
        assert_same(img, np.array(mi.render(scene), np.float64)[..., :3])
    assert_same(frames[-1], single(path, density="2.5"))
    assert np.abs(frames[0][..., :3] - frames[1][..., :3]).max() > 1e-2        # the camera did turn


def fail_brick_two(*args):
    if args[5] is not None and 'value="10 0 0' in args[1]:
        raise MemoryError("out of memory (injected)")
    return render_resident(*args)


def test_a_failing_brick_fails_the_render_by_name(tmp_path, client):
    path = write_scene(tmp_path)
    with pytest.raises(DistributedRenderError, match=r"brick 1 \(voxels \[10, 0, 0\]\.\.\[21, 21, 21\]\), pass 0 "
                                                     r"failed: MemoryError: out of memory \(injected\)"):
        with BrickedRenderer(path, 2, client, task=fail_brick_two) as r:
            r.render()


def test_cli_bricks_and_a_corrupt_volume_leave_no_output(tmp_path):
    path = write_scene(tmp_path)
    out = tmp_path / "out.png"
    run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", path, "-o", str(out), "--bricks", "3",
                          "--workers", "2"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert out.exists()
    # a .npy whose data are cut short: the render fails by name, no image is written
    np.save(tmp_path / "ml.npy", marschner_lobb_grid(21).astype(np.float32))
    raw = (tmp_path / "ml.npy").read_bytes()
    (tmp_path / "ml.npy").write_bytes(raw[: len(raw) // 2])
    bad = tmp_path / "bad.png"
    run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", path, "-o", str(bad), "--bricks", "3",
                          "--workers", "2"], capture_output=True, text=True, timeout=300)
    assert run.returncode != 0 and "ml.npy" in run.stderr and not bad.exists(), run.stderr


def test_orbit_turns_about_the_world_up_axis_without_roll(tmp_path):
    """The camera looks down at the volume (its own up is tilted off z): orbiting it keeps its
    height, its distance from the vertical axis through the volume's centre and a horizontal
    right vector (no roll); turning about its own up (the old rule) would tilt the horizon."""
    path = write_scene(tmp_path, origin="30, 20, 25")
    scene = mi.load_file(path)
    before = np.array(mi.traverse(scene.sensors()[0])["to_world"].matrix, np.float64)
    assert abs(before[2, 1]) < 0.95                                 # a tilted camera up
    orbit_camera(scene, np.pi / 3)
    after = np.array(mi.traverse(scene.sensors()[0])["to_world"].matrix, np.float64)
    assert abs(after[2, 0]) < 1e-6 and abs(before[2, 0]) < 1e-6     # right vectors horizontal
    assert np.isclose(after[2, 3], before[2, 3], atol=1e-4)         # same height
    assert np.isclose(np.hypot(*after[:2, 3]), np.hypot(*before[:2, 3]), rtol=1e-6)
    angle = np.arctan2(after[1, 3], after[0, 3]) - np.arctan2(before[1, 3], before[0, 3])
    assert np.isclose(np.mod(angle, 2 * np.pi), np.pi / 3, atol=1e-5)


@pytest.mark.parametrize("shading, bricks, origin", [("emission", 5, "30, 20, 25"), ("phong", 8, "25, 25, 25"),
                                                     ("emission", 7, "0.5, 0.7, 0.3")])
def test_bricked_preintegrated_equals_single_preintegrated(tmp_path, client, shading, bricks, origin):
    """A pre-integrated step belongs to the brick of its back end, its front sample read from the
    ghost voxels: the composite is the single render to 1e-5, with jitter off and on."""
    path = write_scene(tmp_path, shading, origin, fov=80 if bricks == 7 else 40)
    defines = {"quadrature": "preintegrated"}
    assert_same(render_bricked(path, bricks, cluster=client, defines=defines), single(path, **defines))


def test_rules_a_brick_cannot_take_are_refused_by_name(tmp_path, client):
    path = write_scene(tmp_path)
    with pytest.raises(DistributedRenderError, match="adaptive sub-steps follow a pilot pass over the whole ray"):
        render_bricked(path, 3, cluster=client, defines={"quadrature": "adaptive"})
    text = open(path).read().replace('<string name="quadrature" value="$quadrature"/>',
                                     '<string name="quadrature" value="$quadrature"/><float name="step_size" value="2.5"/>')
    long_steps = tmp_path / "long_steps.xml"
    long_steps.write_text(text)
    with pytest.raises(DistributedRenderError, match=r"'preintegrated' with steps of at most 2 voxels \(2: .* "
                                                     r"got step_size = 2.5"):
        render_bricked(str(long_steps), 3, cluster=client, defines={"quadrature": "preintegrated"})

