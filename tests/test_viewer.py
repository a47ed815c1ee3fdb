"""The browser viewer as a user meets it: ``dvr-mi view`` started as a command, its page in a real
browser (Debian's Chromium through Playwright), the mouse on the image and on the editor, the
controls, Save scene then ``dvr-mi render``, bad input, two pages, Ctrl-C."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import CT_HEAD
from dvr_mi.validation.bench import viewer as bench_viewer
from dvr_mi.validation.bench.viewer import acted, settle, state, stop   # stop: Ctrl-C, a kill (and an error) past 30 s

pytestmark = [pytest.mark.needs_data(CT_HEAD)]

CHROMIUM = "/usr/bin/chromium"
DVR_MI = [sys.executable, "-m", "dvr_mi.cli"]

#: A small still frame (the tests' pixels, not the viewer's default): 160^2, 2 spp.
SMALL = ["-D", "res=160", "-D", "spp=2"]


def start_viewer(args, cwd):
    """``dvr-mi view ARGS --no-browser`` as a process (its stderr in ``cwd/viewer.log``, read
    back by ``proc.log``): (process, its URL)."""
    log = open(os.path.join(cwd, "viewer.log"), "w+")
    proc, url = bench_viewer.start_viewer(args, cwd, log)
    proc.log = log
    return proc, url


@pytest.fixture(scope="module")
def browser():
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} absent: apt-get install chromium (make test's set-up installs it)")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    folder = tmp_path_factory.mktemp("viewer")
    proc, url = start_viewer([CT_HEAD, "--preset", "ct-bone", *SMALL], folder)
    yield proc, url, folder
    stop(proc)


def open_page(browser, url):
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(url)
    settle(page)
    return page


def image(page):
    """The image on screen, as the page shows it (RGB array)."""
    from PIL import Image
    import io
    return np.asarray(Image.open(io.BytesIO(page.locator("#view img").screenshot())).convert("RGB"), np.float32)


def drag(page, selector, dx, dy, steps=20, button="left", start=(0.5, 0.5)):
    box = page.locator(selector).bounding_box()
    x, y = box["x"] + start[0] * box["width"], box["y"] + start[1] * box["height"]
    page.mouse.move(x, y)
    page.mouse.down(button=button)
    for i in range(1, steps + 1):
        page.mouse.move(x + dx * i / steps, y + dy * i / steps)
        time.sleep(0.01)
    page.mouse.up(button=button)


def read_exr(path):
    import mitsuba as mi
    return np.array(mi.Bitmap(str(path)), np.float32)[..., :3]


def test_the_page_shows_the_volume_and_a_drag_orbits(browser, viewer):
    _, url, _ = viewer
    page = open_page(browser, url)
    before = image(page)
    assert before.std() > 5, "the page shows a flat image"
    assert "160x160, riemann, 2 spp: still" in state(page, "status")
    first = state(page, "frame_id")
    drag(page, "#view", 120, 0)
    last = settle(page, after=first)
    assert last > first + 1                              # frames during the drag, then the still ones
    after = image(page)
    assert np.abs(after - before).mean() > 3, "the drag did not turn the view"
    page.click("#reset")
    settle(page, after=last)
    time.sleep(0.3)
    assert np.abs(image(page) - before).mean() < 1.5     # the view of the start (JPEG aside)
    first = state(page, "frame_id")
    drag(page, "#view", 200, 60, steps=150)              # a long drag: seconds of events, frames all along
    settle(page, after=first, timeout=30)
    assert not page.errors, page.errors
    page.close()


def test_an_opacity_drag_then_save_scene_renders_the_same_frame(browser, viewer, tmp_path):
    """Drag an opacity point of the editor: the image changes; Save image (EXR) and Save scene,
    then ``dvr-mi render`` of the saved scene: the same frame to 1e-6 (same size, rule, spp,
    seed and kernels)."""
    _, url, folder = viewer
    page = open_page(browser, url)
    doc = state(page, "tf_doc")
    before = image(page)
    # the fourth opacity point (800 HU, 0.45) dragged down: less bone
    pts = doc[0]["Points"]
    at, box = page.evaluate("window.dvrEditor.pointAt('opacity', 3)"), page.locator("#tf-editor").bounding_box()
    first = state(page, "frame_id")
    drag(page, "#tf-editor", 0, 40, start=((at["x"] - box["x"]) / box["width"], (at["y"] - box["y"]) / box["height"]))
    settle(page, after=first)
    edited = state(page, "tf_doc")
    assert edited[0]["Points"][13] < pts[13] - 0.1, (edited[0]["Points"], pts)
    assert np.abs(image(page) - before).mean() > 1.0
    scene, exr = tmp_path / "saved.xml", tmp_path / "still.exr"
    page.fill("#scene-path", str(scene))
    page.click("#save-scene")
    page.fill("#image-path", str(exr))
    page.click("#save-image")
    deadline = time.monotonic() + 20
    while not (exr.exists() and scene.exists()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "wrote" in state(page, "message")
    saved_tf = json.loads((tmp_path / "saved.tf.json").read_text())
    assert saved_tf[0]["Points"] == edited[0]["Points"]
    out = tmp_path / "render.exr"
    r = subprocess.run(DVR_MI + ["render", str(scene), "-o", str(out)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    a, b = read_exr(exr), read_exr(out)
    assert a.shape == b.shape == (160, 160, 3)
    assert np.max(np.abs(a - b)) <= 1e-6 * max(1.0, float(np.abs(b).max())), np.max(np.abs(a - b))
    png = tmp_path / "still.png"                          # the same frame as 8-bit sRGB
    page.fill("#image-path", str(png))
    page.click("#save-image")
    wait_for_message(page, f"wrote {png}")
    from PIL import Image
    from dvr_mi.viewer.frames import srgb8
    assert np.max(np.abs(np.asarray(Image.open(png).convert("RGB"), int) - srgb8(a).astype(int))) <= 1
    page.fill("#image-path", str(tmp_path / "still.tiff"))
    page.click("#save-image")
    wait_for_message(page, "an image file ends in .png or .exr")
    page.close()


def choose(page, selector, option):
    """Pick ``option`` of a vuetify select."""
    page.locator(selector).locator("xpath=ancestor::div[contains(@class, 'v-field')][1]").click()
    page.locator(".v-overlay-container .v-list-item", has_text=re.compile(rf"^\s*{re.escape(option)}\s*$")).first.click()


def test_split_converges_to_a_certified_frame_then_phong_is_estimated(browser, viewer):
    _, url, _ = viewer
    page = open_page(browser, url)
    settle(page, stage="certified", version=acted(page, lambda: choose(page, "#quadrature", "split")))
    assert re.search(r"160x160, split, 2 spp: certified, every pixel within 1e-03", state(page, "status"))
    settle(page, stage="estimated", version=acted(page, lambda: choose(page, "#shading", "phong")))
    assert "estimated" in state(page, "status") and "certified" not in state(page, "status")
    acted(page, lambda: choose(page, "#shading", "emission"))
    settle(page, stage="samples", version=acted(page, lambda: choose(page, "#quadrature", "riemann")))
    page.close()


def test_the_blend_menu_a_dragged_plane_and_the_crop_box(browser, viewer, tmp_path):
    """A MIP from the blend menu, a plane normal to y dragged along its slider, a crop range
    dragged: each a new still frame that differs from the one before; a bad iso value is a
    message and the page goes on. A screenshot of the page with the cut MIP is kept."""
    _, url, _ = viewer
    page = open_page(browser, url)
    shots = [image(page)]
    assert not page.locator("#clip-row").is_visible()         # the plane's slider only with a plane

    def shown():
        """The image once the still frame's picture has reached the page (its state comes first)."""
        deadline = time.monotonic() + 10
        while np.abs(image(page) - shots[-1]).mean() <= 0.5 and time.monotonic() < deadline:
            time.sleep(0.1)
        return image(page)
    settle(page, version=acted(page, lambda: choose(page, "#blend", "maximum")))
    shots.append(shown())
    settle(page, version=acted(page, lambda: choose(page, "#clip", "y")))
    shots.append(shown())
    assert page.locator("#clip-row").is_visible()
    slider = page.locator("#clip-at").locator("xpath=ancestor::div[contains(@class, 'v-slider')][1]")
    box = slider.bounding_box()
    settle(page, version=acted(page, lambda: slider.click(position={"x": box["width"] * 0.2, "y": box["height"] / 2})))
    assert state(page, "clip_at") < 0.4
    shots.append(shown())
    def crop_top():                                    # the range's upper thumb dragged a third to the left
        rng = page.locator("#crop-z_stop").locator("xpath=ancestor::div[contains(@class, 'v-range-slider')][1]")
        thumb = rng.locator(".v-slider-thumb").nth(1).bounding_box()
        width = rng.bounding_box()["width"]
        x, y = thumb["x"] + thumb["width"] / 2, thumb["y"] + thumb["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        for i in range(1, 11):
            page.mouse.move(x - width * 0.3 * i / 10, y)
        page.mouse.up()
    settle(page, version=acted(page, crop_top))
    assert state(page, "crop_z")[1] < 0.8
    shots.append(shown())
    for before, after in zip(shots, shots[1:]):
        assert np.abs(after - before).mean() > 0.5                  # each control changed the frame
    page.screenshot(path=str(tmp_path / "cut_mip.png"))
    choose(page, "#blend", "isosurface")
    page.fill("#iso", "bone")
    wait_for_message(page, "settings not used: iso value must be a number, got 'bone'")
    settle(page, version=acted(page, lambda: page.fill("#iso", "400")))
    assert not state(page, "message")
    assert not page.errors, page.errors
    page.close()


BAD = {
    "non-monotone": (lambda d: d[0]["Points"].__setitem__(12, 100.0), "sorted by x"),
    "too many points": (lambda d: d[0].__setitem__("Points", [v for i in range(10000) for v in (i, 0.1, 0.5, 0)]),
                        "at most 512"),
    "far outside the data": (lambda d: d[0].__setitem__("Points", [1e9, 0, 0.5, 0, 2e9, 1, 0.5, 0]),
                             "far outside the data's range"),
    "not numbers": (lambda d: d[0]["Points"].__setitem__(5, "x"), "not a finite number"),
    "opacity above 1": (lambda d: d[0]["Points"].__setitem__(13, 3.0), "[0, 1]"),
}


def test_malformed_transfer_functions_give_a_message_and_the_page_goes_on(browser, viewer):
    """Each of :data:`BAD` sent as the editor sends an edit: its message in the page, the
    transfer function in use kept, and the page still orbits."""
    _, url, _ = viewer
    page = open_page(browser, url)
    kept = state(page, "tf_doc")
    for case, (spoil, says) in BAD.items():
        doc = json.loads(json.dumps(kept))
        spoil(doc)
        page.evaluate("(d) => window.trame.trigger('tf_edit', [d, false])", doc)
        wait_for_message(page, says)
        page.wait_for_selector("#message", state="visible", timeout=10000)   # the page shows it
        assert state(page, "tf_doc")[0]["Points"] == kept[0]["Points"], case
    first = state(page, "frame_id")
    drag(page, "#view", 40, 0)                           # the page still works
    settle(page, after=first)
    assert not page.errors, page.errors
    page.close()


def test_a_nan_point_an_unknown_preset_and_a_bad_preset_file(browser, viewer, tmp_path):
    _, url, _ = viewer
    page = open_page(browser, url)
    doc = state(page, "tf_doc")
    page.evaluate("(d) => { d[0].Points[5] = NaN; return window.trame.trigger('tf_edit', [d, false]); }", doc)
    wait_for_message(page, "not a finite number")
    page.evaluate("window.trame.state.set('preset', 'ct-nope')")
    wait_for_message(page, "unknown preset 'ct-nope'")
    bad = tmp_path / "bad.json"
    bad.write_text('[{"Name": "x", "RGBPoints": [0, 1, 1], "Points": [0, 0, 0.5, 0]}]')
    page.set_input_files("#tf-file", str(bad))
    wait_for_message(page, "'RGBPoints'")
    bad.write_text("{not json")
    page.set_input_files("#tf-file", str(bad))
    wait_for_message(page, "not used")
    good = tmp_path / "good.json"
    good.write_text(json.dumps([{"Name": "mine", "ColorSpace": "RGB", "RGBPoints": [-1000, 0, 0, 0, 2000, 1, 0.5, 0.2],
                                 "Points": [-1000, 0, 0.5, 0, 300, 0, 0.5, 0, 2000, 0.5, 0.5, 0]}]))
    settle(page, version=acted(page, lambda: page.set_input_files("#tf-file", str(good))))
    assert state(page, "tf_doc")[0]["Name"] == "mine" and not state(page, "message")
    settle(page, version=acted(page, lambda: choose(page, "#preset", "ct-bone")))
    assert state(page, "tf_doc")[0]["Name"] == "CT-Bone"
    page.close()


def wait_for_message(page, text, timeout=10.0):
    deadline = time.monotonic() + timeout
    while text not in (state(page, "message") or "") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert text in (state(page, "message") or ""), state(page, "message")


def test_two_pages_at_once_and_one_closed_while_it_renders(browser, viewer):
    _, url, _ = viewer
    a, b = open_page(browser, url), open_page(browser, url)
    first = state(b, "frame_id")
    drag(a, "#view", 80, 20)
    settle(b, after=first)                               # the other page sees the frames too
    drag(a, "#view", 80, 0, steps=5)
    a.close()                                            # while its frames render
    first = state(b, "frame_id")
    drag(b, "#view", -60, 0)
    settle(b, after=first)
    assert not b.errors, b.errors
    b.close()


def test_load_errors_are_one_line_before_any_server(tmp_path):
    for args, says in ((["missing.nii.gz"], "not found"), ([CT_HEAD, "--preset", "ct-nope"], "ct-nope"),
                       (["scene.xml"], "not found"), ([CT_HEAD, "--port", "70000"], "--port 70000")):
        r = subprocess.run(DVR_MI + ["view", *args, "--no-browser"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 1 and says in r.stderr and "http" not in r.stdout, (args, r.stdout, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def test_ctrl_c_ends_the_viewer(tmp_path):
    proc, url = start_viewer([CT_HEAD, *SMALL], tmp_path)
    import urllib.request
    assert urllib.request.urlopen(url, timeout=30).status == 200
    proc.send_signal(signal.SIGINT)                       # as the terminal's ^C
    t = time.monotonic()
    code = proc.wait(20)
    assert time.monotonic() - t < 2 and code == 130, code
    proc.log.seek(0)
    err = proc.log.read()
    assert err.strip().splitlines()[-1] == "dvr-mi: interrupted" and "Traceback" not in err, err


def test_the_viewer_from_python_and_its_jupyter_view(browser):
    """``dvr_mi.viewer.Viewer``: served from a thread of the calling process (as in a Jupyter
    cell, where the object shows the page in an iframe), the same page; ``stop`` ends it."""
    import urllib.request
    from dvr_mi.viewer import Viewer
    v = Viewer(CT_HEAD, preset="ct-skin", defines={"res": "96", "spp": "1"})
    try:
        assert v.url.startswith("http://127.0.0.1:") and f'src="{v.url}"' in v._repr_html_()
        page = open_page(browser, v.url)
        assert "96x96" in state(page, "status") and image(page).std() > 5
        page.close()
    finally:
        v.stop()
    with pytest.raises(OSError):
        urllib.request.urlopen(v.url, timeout=5)


def test_a_screenshot_of_the_page(browser, viewer, tmp_path):
    """The README's picture of the viewer, which this test takes: with DVR_MI_SCREENSHOT set to a
    path, of the CT head at the viewer's own 512^2 with Phong shading, kept there; else of the
    module's small viewer (the same page, fewer pixels to render)."""
    keep = os.environ.get("DVR_MI_SCREENSHOT")
    proc, url = start_viewer([CT_HEAD, "--preset", "ct-bone", "-D", "shading=phong"], tmp_path) if keep \
        else (None, viewer[1])
    try:
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(url)
        settle(page)
        first = state(page, "frame_id")
        drag(page, "#view", -60, 25)
        settle(page, after=first)
        path = keep or str(tmp_path / "viewer.png")
        page.screenshot(path=path)
        from PIL import Image
        shot = np.asarray(Image.open(path).convert("RGB"), np.float32)
        assert shot.shape == (800, 1280, 3) and shot.std() > 20
        page.close()
    finally:
        if proc is not None:
            stop(proc)
