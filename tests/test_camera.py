"""dvr_mi.render.camera: the command line's views and moves about the volume's centre and the scene's up
axis, checked against their geometry, and ``dvr-mi render`` with them in every mode against the
single render of the scene with the same move."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.render.camera import CameraMove, look_at, orbit_angles, up_axis, view_frame

from conftest import CT_HEAD, scene_path

ROOT = os.path.join(os.path.dirname(__file__), "..")
C = np.array([10.0, -5.0, 3.0])
UP = np.array([0.0, 0.0, 1.0])


def camera(origin=(40.0, 60.0, 30.0)):
    return look_at(origin, C, UP)


def position(m):
    return np.asarray(m)[:3, 3]


@pytest.mark.parametrize("view, where, up", [
    ("front", [0, 1, 0], [0, 0, 1]), ("back", [0, -1, 0], [0, 0, 1]),
    ("right", [1, 0, 0], [0, 0, 1]), ("left", [-1, 0, 0], [0, 0, 1]),
    ("top", [0, 0, 1], [0, 1, 0]), ("bottom", [0, 0, -1], [0, 1, 0])])
def test_views_snap_to_the_axes_at_the_cameras_distance(view, where, up):
    """The camera at (40, 60, 30) looks from the +y side (its largest horizontal offset from the
    centre): front is +y, right = front x up = +x; top sees the front at the top of the image."""
    m = camera()
    v = view_frame(m, C, UP, view)
    dist = np.linalg.norm(position(m) - C)
    assert np.allclose(position(v), C + dist * np.array(where), atol=1e-9)
    assert np.allclose(v[:3, 2], -np.array(where), atol=1e-12)         # looking at the centre
    assert np.allclose(v[:3, 1], up, atol=1e-12)


def test_elevation_raises_the_camera_and_azimuth_turns_it_about_up():
    m = camera()
    back = position(m) - C
    horizontal = math.hypot(back[0], back[1])
    e0 = math.degrees(math.atan2(back[2], horizontal))
    up = CameraMove(elevation=25).matrix(m, C, UP)
    b = position(up) - C
    assert math.degrees(math.atan2(b[2], math.hypot(b[0], b[1]))) == pytest.approx(e0 + 25, abs=1e-9)
    assert np.linalg.norm(b) == pytest.approx(np.linalg.norm(back), rel=1e-12)
    turned = CameraMove(azimuth=90).matrix(m, C, UP)
    t = position(turned) - C
    assert np.allclose(t, [-back[1], back[0], back[2]], atol=1e-9)      # counter-clockwise from above
    # the two commute (elevation is about the camera's own horizontal axis), and the frame stays
    # a rotation: no roll, no shear
    both = CameraMove(azimuth=70, elevation=-30).matrix(m, C, UP)
    other = CameraMove(elevation=-30).matrix(CameraMove(azimuth=70).matrix(m, C, UP), C, UP)
    assert np.allclose(both, other, atol=1e-9)
    assert np.allclose(both[:3, :3].T @ both[:3, :3], np.eye(3), atol=1e-12)
    assert abs(np.cross(both[:3, 2], UP) @ both[:3, 1]) < 1e-12         # its up stays in the vertical plane


def test_zoom_dollies_towards_the_centre_and_orbits_keep_the_scenes_up():
    m = camera()
    z = CameraMove(zoom=4).matrix(m, C, UP)
    assert np.allclose(position(z) - C, (position(m) - C) / 4)
    assert np.allclose(z[:3, :3], m[:3, :3])
    # over the pole (elevation 80: the camera's up is nearly horizontal) an orbit still turns
    # about the scene's up axis, the one of the camera before the move
    high = CameraMove(elevation=80)
    for angle in orbit_angles(4):
        f = high.matrix(m, C, UP, turn=angle)
        assert (position(f) - C)[2] == pytest.approx((position(high.matrix(m, C, UP)) - C)[2], abs=1e-9)
    assert up_axis(high.matrix(m, C, UP)[:3, 1]) != [0.0, 0.0, 1.0]    # what the camera's own up would give


@pytest.mark.parametrize("bad, message", [({"view": "side"}, "view must be one of front, back"),
                                          ({"zoom": 0.0}, "zoom must be > 0"),
                                          ({"azimuth": float("nan")}, "azimuth must be a finite number")])
def test_bad_moves_are_refused_by_name(bad, message):
    with pytest.raises(ValueError, match=message):
        CameraMove(**bad)


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def moved_render(path, move, turn=0.0, **defines):
    scene = mi.load_file(path, **defines)
    move.apply(scene, turn)
    return np.array(mi.render(scene), np.float64)[..., :3]


MOVE = ["--view", "left", "--elevation", "35", "--azimuth", "-20", "--zoom", "1.4"]
MOVED = CameraMove("left", -20.0, 35.0, 1.4)


def test_cli_moves_equal_the_moved_single_render(tmp_path):
    out = tmp_path / "moved.exr"
    r = cli(scene_path("demo.xml"), "-o", str(out), "-D", "res=24", "-D", "spp=1", *MOVE)
    assert r.returncode == 0, r.stderr
    img = np.array(mi.Bitmap(str(out)), np.float64)
    assert np.array_equal(img, moved_render(scene_path("demo.xml"), MOVED, res="24", spp="1"))
    assert not np.array_equal(img, moved_render(scene_path("demo.xml"), CameraMove(), res="24", spp="1"))
    r = cli(scene_path("demo.xml"), "-o", str(out), "--zoom", "-2")
    assert r.returncode != 0 and r.stderr.strip() == "dvr-mi: --zoom must be > 0, got -2.0"


def test_cli_orbit_and_bricks_start_from_the_moved_view(tmp_path):
    """--orbit: frame i is the moved camera turned by i 2 pi / N about the scene's up axis;
    --bricks: the moved single render to float32 round-off (the bound of test_distributed)."""
    from test_distributed import assert_same
    out = tmp_path / "turn.exr"
    d = {"res": "20", "spp": "1"}
    r = cli(scene_path("demo.xml"), "-o", str(out), "--orbit", "2", "--workers", "1", "-D", "res=20", "-D", "spp=1",
            *MOVE)
    assert r.returncode == 0, r.stderr
    for i, angle in enumerate(orbit_angles(2)):
        img = np.array(mi.Bitmap(str(tmp_path / f"turn_{i:04d}.exr")), np.float64)
        assert np.array_equal(img, moved_render(scene_path("demo.xml"), MOVED, angle, **d))
    out = tmp_path / "bricks.exr"
    r = cli(scene_path("marschner_lobb.xml"), "-o", str(out), "--bricks", "3", "--workers", "1", "-D", "res=20",
            "-D", "spp=1", "-D", "n=24", *MOVE)
    assert r.returncode == 0, r.stderr
    scene = mi.load_file(scene_path("marschner_lobb.xml"), n="24", **d)
    scene.integrator().termination = 1.0                          # bricks composite without early termination
    MOVED.apply(scene)
    assert_same(np.array(mi.Bitmap(str(out)), np.float64), np.array(mi.render(scene), np.float64)[..., :3])


@pytest.mark.needs_data(CT_HEAD)
def test_a_volume_file_seen_from_its_patients_right(tmp_path):
    """--view right of a volume file: the camera on the patient's right (+x, RAS), the face
    (anterior, +y) on the image's right, the top of the head up."""
    out = tmp_path / "right.exr"
    r = cli(CT_HEAD, "-o", str(out), "--preset", "ct-bone", "--view", "right", "-D", "res=48", "-D", "spp=1",
            "--save-scene", str(tmp_path / "s.xml"))
    assert r.returncode == 0, r.stderr
    scene = mi.load_file(str(tmp_path / "s.xml"), res="48", spp="1")
    CameraMove("right").apply(scene)
    m = np.array(scene.sensors()[0].world_transform().matrix, np.float64).reshape(4, 4)
    assert np.allclose(m[:3, 2], [-1, 0, 0], atol=1e-6)           # looking from +x towards -x
    assert np.allclose(m[:3, 0], [0, -1, 0], atol=1e-6)           # the image's left: posterior
    assert np.allclose(m[:3, 1], [0, 0, 1], atol=1e-6)            # its up: superior
    assert np.array_equal(np.array(mi.Bitmap(str(out)), np.float64), np.array(mi.render(scene), np.float64)[..., :3])


@pytest.mark.parametrize("origin, target, fov, size", [
    ((3.0, 2.0, 2.5), (0.1, 0.0, -0.2), 40.0, (48, 48)),
    ((0.3, -2.5, 0.6), (0.0, 0.0, 0.0), 70.0, (64, 40)),
    ((1.2, 1.1, 0.9), (0.0, 0.0, 0.0), 25.0, (33, 57))])
def test_a_box_projects_to_a_rectangle_holding_every_pixel_whose_ray_meets_it(origin, target, fov, size):
    """pixel_rectangle against the rays themselves: every pixel whose ray (at 9 x 9 points of its
    square) meets the box lies in the rectangle, and the rectangle is no more than its margin
    wider than those pixels' extent."""
    from dvr_mi.render.camera import pixel_rectangle
    from dvr_mi.space.geometry import box_corners
    mi.set_variant("llvm_ad_rgb")
    lo, hi = np.array([-0.4, -0.2, -0.3]), np.array([0.1, 0.5, 0.2])
    sensor = mi.load_dict({"type": "perspective", "fov": fov, "fov_axis": "x",
                           "to_world": mi.ScalarTransform4f().look_at(origin, target, [0, 0, 1]),
                           "film": {"type": "hdrfilm", "width": size[0], "height": size[1]}})
    W, H = size
    sub = (np.arange(9) + 0.5) / 9
    px, py, sx, sy = np.meshgrid(np.arange(W), np.arange(H), sub, sub, indexing="ij")
    u, v = ((px + sx) / W).ravel(), ((py + sy) / H).ravel()
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(u, v), mi.Point2f(0.5, 0.5))
    o, d = np.array(ray.o, np.float64).reshape(3, -1).T, np.array(ray.d, np.float64).reshape(3, -1).T
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    near, far = np.minimum(t0, t1).max(axis=1), np.maximum(t0, t1).min(axis=1)
    hit = (near <= far) & (far > 0)
    rows, cols = py.ravel()[hit], px.ravel()[hit]
    m = np.array(sensor.world_transform().matrix, np.float64)
    corners = box_corners(lo, hi)
    r0, c0, h, w = pixel_rectangle(m, fov, size, corners)
    assert rows.size > 0
    assert r0 <= rows.min() and rows.max() < r0 + h and c0 <= cols.min() and cols.max() < c0 + w
    assert rows.min() - r0 <= 2 and r0 + h - rows.max() <= 3 and cols.min() - c0 <= 2 and c0 + w - cols.max() <= 3
    assert 0 < h * w < W * H
