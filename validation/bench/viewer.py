"""The viewer in a real browser, measured where the user sees it (``make bench``).

``dvr-mi view`` of the CT head (``Cranium.inv3``, ``ct-bone``, still frame 512x512, 4 spp) is
started as a command; Debian's Chromium (Playwright) shows the page with the image at 512x512
CSS pixels. A script then drags for 5 s on the image (an orbit) and for 5 s on an opacity point
of the editor, a mouse event every 10 ms, and, after a warm-up, measures in the page:

* frames per second drawn during each drag (new frames: the server's frame number, each
  followed by its image's ``load``; trame-rca's re-encodings of a frame are not counted);
* the time from an input event to its frame drawn: for each frame, the page's newest input
  event before the server received the newest input that frame shows (the server stamps
  ``frame_input_time``; both clocks are this machine's), to the frame's ``load``; median and
  95th percentile;
* from the mouse's release to the full-size frame drawn, and (with ``quadrature`` split,
  tolerance 1e-3) to the certified frame drawn.

Prints a table (the CPU and date named) and writes JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np

from ..records import write_json
from ..timing import machine_info

CT = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
CHROMIUM = "/usr/bin/chromium"

#: The page's own stamps: every input event, every image drawn, every state change of a frame.
PROBE = """
window.__bench = {inputs: [], loads: [], stages: []};
const now = () => performance.timeOrigin + performance.now();
for (const kind of ["mousemove", "mousedown", "mouseup", "wheel"]) {
  window.addEventListener(kind, () => window.__bench.inputs.push(now()), true);
}
document.addEventListener("load", (e) => {
  if (e.target.tagName === "IMG") window.__bench.loads.push(now());
}, true);
(function watch() {
  if (!window.trame || !window.trame.state) return setTimeout(watch, 50);
  window.trame.state.watch(["frame_id"], (id) => {
    const s = window.trame.state;
    window.__bench.stages.push([now(), id, s.get("frame_stage"), 1000 * s.get("frame_input_time"), s.get("status")]);
  });
})();
"""


def start_viewer(args, cwd, log):
    """``dvr-mi view`` as a command (its stderr to the file ``log``): (process, URL)."""
    proc = subprocess.Popen([sys.executable, "-m", "dvr_mi.cli", "view", *args, "--no-browser"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=log, text=True)
    while True:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the viewer ended ({proc.wait()})")
        m = re.search(r"(http://\S+/)", line)
        if m:
            return proc, m.group(1)


def stop(proc):
    """Ctrl-C the viewer; kill it if it has not ended within 30 s (no process left behind)."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise RuntimeError("the viewer did not end within 30 s of Ctrl-C (killed)") from None


def state(page, key):
    """The page's trame state ``key`` (None before the client is up)."""
    return page.evaluate(f"window.trame && window.trame.state ? window.trame.state.get({json.dumps(key)}) : null")


def settle(page, timeout=90.0, stage=None, after=0, version=0):
    """Wait for the still frames to end (the last stage of the newest input shown, of ``stage``
    where given, a frame after frame number ``after``, showing input ``version`` or later: see
    :func:`acted`); returns the frame's number."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if state(page, "frame_final") and (stage is None or state(page, "frame_stage") == stage) and \
                (state(page, "frame_id") or 0) > after and (state(page, "frame_version") or 0) >= version:
            return state(page, "frame_id")
        time.sleep(0.05)
    raise RuntimeError(f"no still frame within {timeout} s: {state(page, 'status')} {state(page, 'message')}")


def acted(page, action, timeout=30.0):
    """Do ``action()`` (a control of the page) and return the input version the server gave it
    (``input_version``), for :func:`settle` to wait for the frames that show it."""
    before = state(page, "input_version") or 0
    action()
    deadline = time.monotonic() + timeout
    while (state(page, "input_version") or 0) <= before:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the server took no input within {timeout} s: {state(page, 'message')}")
        time.sleep(0.02)
    return state(page, "input_version")


def drag(page, x, y, seconds, path):
    """Hold the left button at (x, y) and move along ``path(t)`` (pixel offsets) for ``seconds``,
    an event every 10 ms; returns (start, release) in the page's clock (ms)."""
    page.mouse.move(x, y)
    page.mouse.down()
    t0 = page.evaluate("performance.timeOrigin + performance.now()")
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        dx, dy = path(time.monotonic() - start)
        page.mouse.move(x + dx, y + dy)
        time.sleep(0.01)
    t1 = page.evaluate("performance.timeOrigin + performance.now()")
    page.mouse.up()
    return t0, t1


def measure_drag(page, x, y, seconds, path):
    page.evaluate("window.__bench.inputs = []; window.__bench.loads = []; window.__bench.stages = []")
    t0, t1 = drag(page, x, y, seconds, path)
    b = page.evaluate("window.__bench")
    frames = [st for st in b["stages"] if t0 <= st[0] <= t1]            # new frames (not re-encodings)
    inputs = np.array(sorted(b["inputs"]))
    latencies = []
    for t_state, _, stage, received, *_ in b["stages"]:
        if not (t0 <= t_state <= t1) or stage != "interactive":
            continue
        drawn = next((t for t in b["loads"] if t >= t_state - 1.0), None)      # the image after its state
        before = inputs[inputs <= received + 1.0]                             # the event it shows
        if drawn is not None and len(before):
            latencies.append(drawn - before[-1])
    lat = np.array(latencies) if latencies else np.array([np.nan])
    return {"fps": len(frames) / ((t1 - t0) / 1e3), "frames": len(frames), "latency_median_ms": float(np.median(lat)),
            "latency_p95_ms": float(np.percentile(lat, 95)), "latencies": len(latencies)}, t1


def release_to(page, t_release, stage, timeout=30.0):
    """ms from the release to the image drawn after the state of the first frame of ``stage``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        b = page.evaluate("window.__bench")
        hit = next((s for s in b["stages"] if s[0] >= t_release and s[2] == stage), None)
        if hit:
            drawn = next((t for t in b["loads"] if t >= hit[0] - 1.0), None)
            if drawn is not None:
                return drawn - t_release, hit[4]
        time.sleep(0.05)
    raise RuntimeError(f"no {stage} frame within {timeout} s; the last states: {b['stages'][-4:]}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not os.path.exists(CT) or not os.path.exists(CHROMIUM):
        raise SystemExit(f"bench.viewer: needs {CT} (apt-get install invesalius-examples) and {CHROMIUM}")
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    machine = machine_info()
    from playwright.sync_api import sync_playwright
    import tempfile
    log = tempfile.TemporaryFile("w+")
    proc, url = start_viewer([CT, "--preset", "ct-bone"], os.getcwd(), log)
    out = {"machine": machine, "display": 512}
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1300, "height": 602})     # the image: 512 CSS pixels
            page.add_init_script(PROBE)
            page.goto(url)
            settle(page)
            box = page.locator("#view").bounding_box()
            out["display"] = round(box["width"])
            cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

            def circle(t):
                return 150 * np.sin(2 * np.pi * t / 2.5), 40 * np.sin(2 * np.pi * t / 1.25)
            measure_drag(page, cx, cy, 1.5, circle)                            # warm-up: every size compiled
            settle(page)
            out["orbit"], t_release = measure_drag(page, cx, cy, args.seconds, circle)
            out["orbit"]["release_to_full_ms"], _ = release_to(page, t_release, "full")
            settle(page)
            at = page.evaluate("window.dvrEditor.pointAt('opacity', 3)")      # the 800 HU point
            px, py = at["x"], at["y"]

            def updown(t):
                return 0.0, 40 * np.sin(2 * np.pi * t / 2.0)
            measure_drag(page, px, py, 1.0, updown)
            settle(page)
            out["opacity"], t_release = measure_drag(page, px, py, args.seconds, updown)
            out["opacity"]["release_to_full_ms"], _ = release_to(page, t_release, "full")
            settle(page)
            page.evaluate("window.trame.state.set('quadrature', 'split')")
            settle(page, stage="certified")
            measure_drag(page, cx, cy, 1.0, circle)
            settle(page, stage="certified")
            page.evaluate("window.__bench.stages = []; window.__bench.loads = []")
            _, t_release = drag(page, cx, cy, 1.0, circle)
            out["release_to_full_split_ms"], _ = release_to(page, t_release, "full")
            out["release_to_certified_ms"], out["certified_status"] = release_to(page, t_release, "certified")
            browser.close()
    finally:
        stop(proc)
        log.seek(0)
        errors = log.read()
        if errors.strip():
            print(f"the viewer's stderr:\n{errors[-3000:]}", file=sys.stderr)
    print(f"# viewer in Chromium: CT head, ct-bone, still 512x512 4 spp, image shown at {out['display']} CSS px; "
          f"{machine['cpu']}, {machine['cpus']} cores, {machine['date']}")
    print("| drag (5 s) | frames/s shown | event to frame, median ms | 95th percentile ms | release to full size ms |")
    print("|---|---|---|---|---|")
    for name in ("orbit", "opacity"):
        r = out[name]
        print(f"| {name} | {r['fps']:.1f} | {r['latency_median_ms']:.0f} | {r['latency_p95_ms']:.0f} | "
              f"{r['release_to_full_ms']:.0f} |")
    print(f"split, tolerance 1e-3: release to full size {out['release_to_full_split_ms']:.0f} ms, to the certified "
          f"frame {out['release_to_certified_ms']:.0f} ms ({out['certified_status']})")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
