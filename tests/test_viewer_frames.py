"""The viewer's frames without a browser: the camera's turntable, the settings' checks, the
transfer function the page sends, kernel reuse across camera moves and edits, Save scene of a
shipped scene from another folder, and the frame loop's choice of sizes and stages."""
import math
import subprocess
import sys

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from conftest import CT_HEAD, scene_path
from dvr_mi.classification.transfer_function import BETWEEN_POINTS, from_dict, to_paraview, parse_inline
from dvr_mi.viewer.frames import FrameLoop, srgb8
from dvr_mi.viewer.view import Orbit, Settings, ViewerError, View


def test_orbit_turns_about_up_without_roll():
    o = Orbit(centre=(0, 0, 0), up=(0, 0, 1), front=(0, 1, 0), distance=10)
    assert np.allclose(o.eye(), [0, 10, 0])
    assert np.allclose(o.rotated(90, 0).eye(), [-10, 0, 0])
    up = o.rotated(0, 45)
    assert np.allclose(up.eye(), [0, 10 / math.sqrt(2), 10 / math.sqrt(2)])
    assert o.rotated(0, 500).elevation == 89.0                    # never over the pole
    m = o.rotated(33, 20).matrix()
    assert abs(m[:3, 0] @ [0, 0, 1]) < 1e-12                      # the camera's left stays horizontal: no roll
    assert np.allclose(o.zoomed(2).eye(), [0, 5, 0])
    panned = o.panned(0.5, 0.0, fov=90)                          # half the view's height (20) to the right
    assert np.allclose(panned.eye() - o.eye(), panned.pan) and np.allclose(np.abs(panned.pan), [10, 0, 0])
    back = Orbit.of(o.rotated(40, 10).matrix(), (0, 0, 0))
    assert np.allclose(back.eye(), o.rotated(40, 10).eye())


@pytest.mark.parametrize("bad, says", [
    (dict(shading="toon"), "shading must be one of emission, phong"),
    (dict(quadrature="simpson"), "quadrature must be one of riemann, preintegrated, split"),
    (dict(tolerance=0.0), "tolerance must be a number from 1e-06 to 0.5"),
    (dict(size=5), "image size must be a whole number of pixels from 16 to 4096"),
    (dict(spp=0), "samples per pixel must be from 1 to 1024"),
    (dict(background=float("nan")), "background must be a number"),
    (dict(light=(0, 0, 0)), "light direction must be three finite numbers, not all 0"),
    (dict(blend="xray"), "blend must be one of composite, maximum, minimum, average, isosurface, additive"),
    (dict(clip="w"), "clipping plane must be one of none, x, y, z"),
    (dict(clip_at=1.5), "clipping plane position must be a number from 0 to 1"),
    (dict(crop=(0.5, 0, 0, 0.4, 1, 1)), "crop box must keep part of each axis (from < to, fractions from 0 to 1)"),
])
def test_settings_name_what_is_wrong(bad, says):
    with pytest.raises(ViewerError, match=re.escape(says)):
        Settings(**bad).checked()


import re  # noqa: E402


def test_the_editors_points_are_the_transfer_functions():
    """A ParaView document marked extinction-linear reads back as the transfer function it was
    written from (few control points: split takes it), where VTK's opacity-linear reading
    samples the opacity densely."""
    tf = parse_inline("0 0 0 0 0; 0.3 0.2 0.1 0 0.5; 1 1 0.9 0.8 4")
    doc = to_paraview(tf)
    back = from_dict(doc)
    assert len(back.sigma_x) == 3 and np.allclose(back.sigma, tf.sigma, rtol=1e-12)
    assert np.allclose(back.color_rgb, tf.color_rgb, atol=1e-12)
    vtk_way = from_dict([{k: v for k, v in doc[0].items() if k != BETWEEN_POINTS}])
    assert len(vtk_way.sigma_x) > 1000 and np.allclose(vtk_way.extinction(tf.sigma_x), tf.sigma, rtol=1e-9)


@pytest.fixture(scope="module")
def view():
    s = View(scene_path("ct_head.xml"), defines={"res": "48", "spp": "2"})
    yield s
    s.close()


def edited(doc, factor):
    d = [dict(doc[0], Points=list(doc[0]["Points"]))]
    d[0]["Points"][1::4] = [min(1.0, a * factor) for a in d[0]["Points"][1::4]]
    return d


@pytest.mark.needs_data(CT_HEAD)
def test_camera_moves_and_edits_replay_without_compiling(view):
    """After a warm-up (a move and an edit: Dr.Jit's second recording makes the changed inputs
    opaque), orbiting and editing the transfer function's values record nothing and compile no
    kernel: every kernel launched comes from the cache. (The kernel history is on from the
    warm-up: Dr.Jit's flags are part of what a recording is for.)"""
    doc = view.tf_document
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for i in range(2):
            view.orbit = view.orbit.rotated(15, 5)
            view.set_transfer_function(edited(doc, 1.0 + 0.1 * i))
            view.render(48, 1, 0)
        recordings = view.recordings
        dr.kernel_history_clear()
        images = []
        for i in range(3):
            view.orbit = view.orbit.rotated(20, -3)
            view.set_transfer_function(edited(doc, 0.7 + 0.2 * i))
            images.append(view.render(48, 1, 0))
        jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert view.recordings == recordings
    assert jit and all(k.get("cache_hit") or k.get("cache_disk") for k in jit), \
        [k for k in jit if not (k.get("cache_hit") or k.get("cache_disk"))][:3]
    assert np.abs(images[0] - images[1]).mean() > 1e-4            # the frames follow the input


@pytest.mark.needs_data(CT_HEAD)
def test_a_frame_equals_mi_render_of_the_same_scene(view):
    """A viewer frame of the shipped scene's own camera, transfer function and settings is the
    frame ``mi.render`` gives (float32 round-off: the same kernels, bit for bit here)."""
    view.orbit = view.home
    view.set_transfer_function(view.tf_document)
    view.set_settings(Settings(**{**view.settings.__dict__, "size": 48, "spp": 2}))
    ours = view.render(48, 2, 0)
    scene = mi.load_file(scene_path("ct_head.xml"), res="48", spp="2")
    medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
    medium.set_transfer_function(from_dict([{**view.tf_document[0], BETWEEN_POINTS: "extinction"}]))
    ref = np.array(mi.render(scene, spp=2, seed=0), np.float32)[..., :3]
    assert np.max(np.abs(ours - ref)) <= 1e-6 * max(1.0, float(ref.max()))


@pytest.mark.needs_data(CT_HEAD)
def test_a_frame_of_a_blend_mode_a_plane_and_a_crop_box_is_mi_renders(view):
    """The viewer's blend menu, its plane along an axis and its crop box are ``dvr``'s ``blend``,
    ``clip_planes`` (the plane through the volume's box at the slider's fraction, normal along the
    axis) and ``crop``: the frame equals ``mi.render`` with that integrator; each control changes it."""
    view.orbit = view.home
    view.set_transfer_function(view.tf_document)
    base = Settings(**{**view.settings.__dict__, "size": 48, "spp": 2})
    lo, hi = view.box
    y = lo[1] + 0.4 * (hi[1] - lo[1])
    cases = [(dict(blend="maximum"), {"blend": "maximum"}),
             (dict(clip="y", clip_at=0.4, clip_flip=True), {"clip_planes": f"{(lo[0] + hi[0]) / 2:.9g} {y:.9g} "
                                                                           f"{(lo[2] + hi[2]) / 2:.9g} 0 -1 0"}),
             (dict(crop=(0.0, 0.0, 0.0, 1.0, 1.0, 0.6)), {"crop": "0 0 0 1 1 0.6"}),
             (dict(blend="isosurface", iso=400.0, shading="phong"), {"blend": "isosurface", "iso_values": "400",
                                                                     "shading": "phong"})]
    scene = mi.load_file(scene_path("ct_head.xml"), res="48", spp="2")
    medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
    medium.set_transfer_function(from_dict([{**view.tf_document[0], BETWEEN_POINTS: "extinction"}]))
    props = {k: v for k, v in view.base_integrator.items()}
    plain = np.array(mi.render(scene, integrator=mi.load_dict({"type": "dvr", **props, "shading": base.shading}),
                               spp=2, seed=0), np.float32)[..., :3]
    for settings, extra in cases:
        view.set_settings(Settings(**{**base.__dict__, **settings}))
        ours = view.render(48, 2, 0)
        ref = np.array(mi.render(scene, integrator=mi.load_dict({"type": "dvr", **props, "shading": base.shading,
                                                                 **extra}), spp=2, seed=0), np.float32)[..., :3]
        assert np.max(np.abs(ours - ref)) <= 1e-6 * max(1.0, float(ref.max())), settings
        assert np.abs(ours - plain).max() > 0.05, settings
    view.set_settings(base)


@pytest.mark.needs_data(CT_HEAD)
def test_a_frame_in_parts_is_the_frozen_frame(view):
    """A long still frame renders in parts (to show its progress and give way to new input):
    the same image as the frozen frame, bit for bit, with a report after each part."""
    view.orbit = view.home.rotated(30, 10)
    whole = view.render(48, 2, 0, quadrature="split")
    reports = []
    parts = view.render(48, 2, 0, quadrature="split", parts=3, progress=lambda *a: reports.append(a))
    assert np.array_equal(whole, parts)
    assert reports == [(1, 3, "tiles"), (2, 3, "tiles"), (3, 3, "tiles")]


@pytest.mark.needs_data(CT_HEAD)
def test_save_scene_of_a_shipped_scene_renders_from_another_folder(view, tmp_path):
    """The shipped scene names its transfer function and volume relative to its folder; the
    saved scene, in another folder, renders the viewer's still frame with ``dvr-mi render``."""
    view.orbit = view.home.rotated(30, 10).zoomed(1.3)
    view.set_settings(Settings(**{**view.settings.__dict__, "size": 48, "spp": 2, "quadrature": "split",
                                     "shading": "phong", "background": 0.1}))
    view.set_transfer_function(edited(view.tf_document, 0.8))
    still = view.render(48, 2, 0)
    xml, tf = view.save_scene(str(tmp_path / "mine.xml"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = elsewhere / "mine.exr"
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", xml, "-o", str(out)], cwd=elsewhere,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    got = np.array(mi.Bitmap(str(out)), np.float32)[..., :3]
    assert np.max(np.abs(got - still)) <= 1e-6 * max(1.0, float(still.max()))
    with pytest.raises(ViewerError, match="not an .xml file"):
        view.save_scene(str(tmp_path / "mine.png"))
    with pytest.raises(ViewerError, match="does not exist"):
        view.save_scene(str(tmp_path / "no" / "such.xml"))


def test_srgb8_is_the_srgb_curve():
    from dvr_mi.classification.transfer_function import linear_to_srgb
    x = np.linspace(0, 1, 1001)
    assert np.max(np.abs(srgb8(x).astype(int) - np.round(255 * linear_to_srgb(x)))) <= 1
    assert srgb8(np.array([np.nan, -1.0, 7.0])).tolist() == [0, 0, 255]


class FakeView:
    def __init__(self, quadrature="split", shading="emission"):
        self.settings = Settings(quadrature=quadrature, shading=shading, size=512, spp=4)


def stills(loop):
    out = []
    while (plan := loop._plan()) is not None:
        out.append(plan)
        loop._shown = (loop.version, plan[4])
    return out


def test_the_frame_loop_plans_interactive_sizes_then_the_still_stages():
    loop = FrameLoop(FakeView(), lambda f: None)
    loop.changed(dragging=True)
    assert loop._plan()[:4] == ("interactive", 64, 1, "riemann")      # nothing measured: the smallest
    loop.cost[(256, "riemann", "emission")] = 0.02
    loop.cost[(384, "riemann", "emission")] = 0.03
    assert loop._plan()[:2] == ("interactive", 256)                    # the largest within 1 / 40 s
    loop.cost[(64, "riemann", "emission")] = 0.001
    loop.cost.pop((256, "riemann", "emission"))
    assert loop._plan()[:2] == ("interactive", 256)                    # predicted from 64^2: 16 ms
    loop.cost[(256, "riemann", "emission")] = 0.03                     # measured: over the budget
    assert loop._plan()[:2] == ("interactive", 192)                    # predicted 9 ms
    loop._shown = (loop.version, "interactive")
    assert loop._plan() is None                                        # a button held still
    loop.last_input -= 1.5                                             # ... for 1.5 s (a lost release)
    assert loop._plan()[:2] == ("full", 512)
    loop.last_input += 1.5
    loop.changed(dragging=False, settled=True)
    assert stills(loop) == [("full", 512, 1, "riemann", 0, False), ("certified", 512, 1, "split", 1, False),
                            ("certified", 512, 4, "split", 2, True)]
    loop = FrameLoop(FakeView("riemann", "phong"), lambda f: None)
    loop.changed(settled=True)
    assert [p[0] for p in stills(loop)] == ["full", "samples"]
    loop = FrameLoop(FakeView("split", "phong"), lambda f: None)
    loop.changed(settled=True)
    loop._shown = (loop.version, 0)
    assert loop._plan()[0] == "estimated"
    loop._shown = (loop.version, "failed")
    assert loop._plan() is None                                        # an error waits for new input


class InstantView(FakeView):
    """Renders at once (zeros), counting its frames."""
    def __init__(self):
        super().__init__("split", "emission")
        self.settings = Settings(quadrature="split", size=32, spp=2)
        self.rendered = []

    def render(self, size, spp, seed, quadrature=None, parts=None, progress=None):
        self.rendered.append((size, spp, quadrature))
        return np.zeros((size, size, 3), np.float32)


def test_the_frame_loop_says_what_it_renders_and_ends_at_the_certified_frame():
    import threading
    view, starts, frames, done = InstantView(), [], [], threading.Event()

    def shown(frame):
        frames.append(frame)
        if frame.final:
            done.set()
    loop = FrameLoop(view, shown, on_start=lambda text, fraction=None: starts.append(text)).start()
    try:
        loop.changed(settled=True)
        assert done.wait(10)
    finally:
        loop.stop()
    assert [f.stage for f in frames] == ["full", "certified", "certified"] and frames[-1].spp == 2
    assert starts[0] == "rendering 32x32, riemann, 1 spp (full)" and starts[-1].startswith(
        "rendering 32x32, split, 2 spp (certified), about")                  # 1 spp measured before
    assert view.rendered == [(32, 1, "riemann"), (32, 1, "split"), (32, 2, "split")]
    assert "certified, every pixel within 1e-03" in frames[-1].status()


class SlowView(InstantView):
    """``split`` takes 0.6 s per sample per pixel in one launch; in parts, 0.05 s a part."""
    def render(self, size, spp, seed, quadrature=None, parts=None, progress=None):
        import time
        self.rendered.append((size, spp, quadrature, parts))
        if quadrature == "split" and parts is None:
            time.sleep(0.6 * spp)
        for done in range(1, (parts or 0) + 1):
            time.sleep(0.05)
            progress(done, parts, "tiles")
        return np.zeros((size, size, 3), np.float32)


def test_a_long_still_frame_shows_its_parts_and_gives_way_to_new_input():
    """A still frame expected to take long renders in parts: the page hears each part done, and
    an input during it ends the frame at the next part (no frame of the old input is shown)."""
    import threading
    import time
    view, starts, frames = SlowView(), [], []
    moved = threading.Event()

    def started(text, fraction=None):
        starts.append((text, fraction))
        if fraction and not moved.is_set():           # the first frame in parts is under way
            moved.set()
            loop.changed(settled=True)                 # new input while the frame renders
    loop = FrameLoop(view, frames.append, on_start=started).start()
    try:
        loop.changed(settled=True)
        deadline = time.monotonic() + 20
        while not (len(frames) >= 4 and frames[-1].final) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        loop.stop()
    assert (2, "split", 5) in [r[1:] for r in view.rendered]      # 1 spp took 0.6 s: 1.2 s in 5 parts
    first, later = frames[0].version, frames[-1].version
    assert later > first and [f.stage for f in frames if f.version == later][-1] == "certified"
    assert not [f for f in frames if f.version == first and f.spp == 2]     # given up for the new input
    assert any(t.endswith(", about 1.2 s: 1 of 5 parts") and abs(f - 0.2) < 1e-12 for t, f in starts if f)
