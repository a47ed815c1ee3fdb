"""The viewer on resident bricks as a user meets it: a Dask cluster started with `dask scheduler`
and two `dask worker` processes, `dvr-mi view SCENE --bricks 4 --scheduler ADDRESS` as a
command, its page in Chromium: an orbit and a transfer-function drag, the still frame equal to
the single render of the saved scene (no early termination, as bricks composite), a worker
killed while the page is open, the page told, and the next frames exact."""
import os
import subprocess
import time

import numpy as np
import psutil
import pytest

from conftest import dask_cli_cluster
from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
from test_viewer import DVR_MI, browser, drag, image, open_page, read_exr, start_viewer, wait_for_message  # noqa: F401
from dvr_mi.validation.bench.viewer import settle, state, stop

SCENE = """<scene version="3.0.0">
<integrator type="dvr"><boolean name="jitter" value="false"/><float name="termination" value="1"/></integrator>
<sensor type="perspective"><float name="fov" value="40"/>
 <transform name="to_world"><lookat origin="40, 30, 32" target="0, 0, 0" up="0, 0, 1"/></transform>
 <film type="hdrfilm"><integer name="width" value="128"/><integer name="height" value="128"/>
  <rfilter type="box"/><string name="pixel_format" value="rgb"/></film>
 <sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
<emitter type="constant"><rgb name="radiance" value="0.05"/></emitter>
<shape type="cube"><transform name="to_world"><scale value="16"/></transform><bsdf type="null"/>
 <medium type="tfmedium" name="interior"><string name="filename" value="ml.npy"/>
  <string name="transfer_function" value="0 0 0 0 0; 0.4 1 0.5 0.2 0.15; 0.6 0.2 0.5 1 0.5; 1 1 1 1 0"/></medium>
</shape>
</scene>"""


def saved_still_equals_single_render(page, folder, name):
    """Save image (EXR) and Save scene from the page, render the saved scene in one process with
    `dvr-mi render`: the same frame to 1e-5 (the bricks' float32 regrouping of the same samples)."""
    exr, scene = folder / f"{name}.exr", folder / f"{name}.xml"
    page.fill("#image-path", str(exr))
    page.click("#save-image")
    wait_for_message(page, f"wrote {exr}")
    page.fill("#scene-path", str(scene))
    page.click("#save-scene")
    wait_for_message(page, f"wrote {scene}")
    out = folder / f"{name}_single.exr"
    r = subprocess.run(DVR_MI + ["render", str(scene), "-o", str(out)], cwd=folder, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    a, b = read_exr(exr), read_exr(out)
    assert a.shape == b.shape == (128, 128, 3)
    assert b.max() > 0.1
    assert np.max(np.abs(a - b)) <= 1e-5, np.max(np.abs(a - b))


def kill_worker(proc):
    """SIGKILL a `dask worker` process and the worker processes its nanny started."""
    parent = psutil.Process(proc.pid)
    for p in parent.children(recursive=True) + [parent]:
        p.kill()
    proc.wait(30)


def test_the_bricked_viewer_orbits_edits_and_survives_a_killed_worker(browser, tmp_path):  # noqa: F811
    np.save(tmp_path / "ml.npy", marschner_lobb_grid(41).astype(np.float32))
    (tmp_path / "scene.xml").write_text(SCENE)
    workers = []
    with dask_cli_cluster(tmp_path, processes=workers) as address:
        proc, url = start_viewer([str(tmp_path / "scene.xml"), "--bricks", "4", "--scheduler", address], tmp_path)
        try:
            page = open_page(browser, url)
            before = image(page)
            assert before.std() > 5, "the page shows a flat image"
            assert "128x128, riemann, 1 spp" in state(page, "status") and "4 bricks on 2 Dask workers" in state(page, "status")
            first = state(page, "frame_id")
            drag(page, "#view", 120, 30)
            last = settle(page, after=first, timeout=60)
            assert last > first + 1                          # frames during the drag, then the still ones
            assert np.abs(image(page) - before).mean() > 3, "the drag did not turn the view"
            # an opacity point of the editor dragged down: less of the second layer
            doc = state(page, "tf_doc")
            at, box = page.evaluate("window.dvrEditor.pointAt('opacity', 2)"), page.locator("#tf-editor").bounding_box()
            shown = image(page)
            drag(page, "#tf-editor", 0, 40, start=((at["x"] - box["x"]) / box["width"],
                                                    (at["y"] - box["y"]) / box["height"]))
            last = settle(page, after=last, timeout=60)
            assert state(page, "tf_doc")[0]["Points"][9] < doc[0]["Points"][9] - 0.05
            assert np.abs(image(page) - shown).mean() > 1.0
            saved_still_equals_single_render(page, tmp_path, "first")
            kill_worker(workers[0])
            drag(page, "#view", -80, 0)
            settle(page, after=last, timeout=120)
            wait_for_message(page, "a Dask worker left", timeout=30)
            saved_still_equals_single_render(page, tmp_path, "after_kill")
            assert not page.errors, page.errors
            page.close()
        finally:
            stop(proc)
    assert "Traceback" not in open(tmp_path / "viewer.log").read()
