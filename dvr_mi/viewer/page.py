"""The viewer's page, on trame (Kitware's Python web framework, ParaView's web stack): the image
streamed by trame-rca's remote-controlled area, the transfer-function editor (``editor.js``, a
canvas: trame has no editor that holds ParaView's opacity points over a histogram), the render
controls (vuetify), the status line, and :func:`serve`.

Mouse on the image: left drag orbits about the volume's centre (no roll), right or shift drag
pans, the wheel zooms; the reset button returns to the scene's own camera.
"""
from __future__ import annotations

import asyncio
import json
import os
import sys
from dataclasses import dataclass

import numpy as np

from .frames import FrameLoop
from ..core.outputs import write_image
from ..core.params import options_of
from .view import CLIP_AXES, VIEW_BLENDS, Settings, ViewerError, View, check_folder
import threading
import webbrowser

#: Degrees of orbit per pixel of drag.
DEGREES_PER_PIXEL = 0.4

#: Zoom per wheel notch.
WHEEL_ZOOM = 1.1

#: JPEG quality of the frames sent while the user drags, and of the still frames.
INTERACTIVE_QUALITY, STILL_QUALITY = 80, 95

EDITOR_JS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "editor.js")


class ImageArea:
    """What trame-rca's area streams (its ``RemoteControlledAreaProtocol``): the newest frame,
    and the mouse events that steer the view's camera."""

    def __init__(self, view: View, frames: FrameLoop):
        self.view, self.frames = view, frames
        self.image = np.zeros((view.settings.size, view.settings.size, 3), np.uint8)
        self._last = None

    @property
    def img_cols_rows(self):
        img = self.image
        return img, img.shape[1], img.shape[0]

    def process_resize_event(self, width, height):
        pass                                       # the image keeps its size; the page scales it

    def process_interaction_event(self, event):
        kind = event.get("type", "")
        pos = event.get("position") or {"x": event.get("x", 0), "y": event.get("y", 0)}
        x, y = float(pos.get("x", 0)), float(pos.get("y", 0))
        s = self.view
        if kind.endswith("ButtonPress"):
            pan = kind.startswith("Right") or kind.startswith("Middle") or bool(event.get("shiftKey"))
            self._last = (x, y, pan)
            self.frames.changed(dragging=True)
        elif kind == "MouseMove" and self._last is not None:
            x0, y0, pan = self._last
            dx, dy = x - x0, y - y0                # vtk.js: y grows upwards
            self._last = (x, y, pan)
            if pan:                                # (the render thread reads s.orbit once per frame)
                h = max(1.0, float(event.get("h") or event.get("height") or 512))
                s.orbit = s.orbit.panned(dx / h, dy / h, s.fov)
            else:
                s.orbit = s.orbit.rotated(-DEGREES_PER_PIXEL * dx, -DEGREES_PER_PIXEL * dy)
            self.frames.changed(dragging=True)
        elif kind.endswith("ButtonRelease"):
            self._last = None
            self.frames.changed(dragging=False, settled=True)
        elif kind in ("MouseWheel", "StartMouseWheel"):
            spin = float(event.get("spinY", 0) or 0)
            s.orbit = s.orbit.zoomed(WHEEL_ZOOM ** (-spin))
            self.frames.changed()


class Page:
    """The page of ``view`` on the trame ``server``: its state, its handlers (each edit checked,
    then handed to the frame loop), its layout; ``frames`` is its :class:`FrameLoop`, started
    when the server is up. The render thread hands frames over to trame's event loop."""

    def __init__(self, server, view: View, fps=20.0):
        self.server, self.state, self.view = server, server.state, view
        self.frames = FrameLoop(view, self._from_thread(self._show), self._from_thread(self._failed), fps=fps,
                                on_start=self._from_thread(self._busy))
        self.area = ImageArea(view, self.frames)
        self.loop = self.handler = None
        self._initial_state()
        self._handlers()
        self._layout()
        server.controller.add("on_server_ready")(self._start)

    def _initial_state(self):
        s, view = self.view.settings, self.view
        edges, counts = view.histogram()
        self.state.update({
            "tf_doc": view.tf_document, "tf_histogram": [edges, counts], "tf_range": list(view.data_range),
            "tf_units": view.units, "presets": view.presets, "preset": None, "tf_file": None,
            "shading": s.shading, "quadrature": s.quadrature, "tolerance": s.tolerance, "step": s.step,
            "size": s.size, "spp": s.spp, "background": round(s.background, 6),
            "light": ", ".join(f"{c:.3g}" for c in s.light),
            "blend": s.blend, "iso": f"{s.iso:.6g}", "clip": s.clip, "clip_at": s.clip_at, "clip_flip": s.clip_flip,
            "crop_x": [s.crop[0], s.crop[3]], "crop_y": [s.crop[1], s.crop[4]], "crop_z": [s.crop[2], s.crop[5]],
            "status": "loading...", "message": "", "busy": "", "busy_percent": -1, "frame_id": 0, "frame_version": 0, "frame_stage": "",
            "frame_final": False, "frame_input_time": 0.0, "input_version": 0,
            "save_scene_path": os.path.abspath("view.xml"), "save_image_path": os.path.abspath("view.png"),
        })

    # -- from the render thread -------------------------------------------------------------------
    def _from_thread(self, fn):
        return lambda *a: self.loop.call_soon_threadsafe(fn, *a)

    def _show(self, frame):
        self.area.image = frame.image
        state = self.state
        with state:
            state.busy = ""
            where = self.view.where()
            state.status = frame.status() + (f"; {where}" if where else "")
            state.frame_id += 1
            state.frame_version, state.frame_stage = frame.version, frame.stage
            state.frame_input_time = frame.input_time
            state.frame_final = frame.final and frame.version == self.frames.version
            notice = self.view.notice()                  # a brick's worker lost, its bricks moved
            if notice:
                state.message = notice
        # one encoding per frame, at the quality of its stage: trame-rca's own second, finer
        # encoding waits for its period's end, which a frame that comes sooner would wait for too
        quality = INTERACTIVE_QUALITY if frame.stage == "interactive" else STILL_QUALITY
        self.handler.update_quality(quality, quality)
        self.handler.update()

    def _busy(self, text, fraction=None):
        state = self.state
        with state:
            state.busy = text
            state.busy_percent = -1 if fraction is None else round(100 * fraction)

    def _failed(self, message):
        state = self.state
        with state:
            state.message = f"render: {message}"

    # -- from the page -------------------------------------------------------------------------------
    def _handlers(self):
        ctrl, state = self.server.controller, self.state
        ctrl.trigger("tf_edit")(self.tf_edit)
        ctrl.trigger("reset_camera")(self.reset_camera)
        ctrl.trigger("save_scene")(self.save_scene)
        ctrl.trigger("save_image")(self.save_image)
        state.change("preset")(self.on_preset)
        state.change("tf_file")(self.on_tf_file)
        state.change("shading", "quadrature", "tolerance", "step", "size", "spp", "background", "light", "blend", "iso",
                     "clip", "clip_at", "clip_flip", "crop_x", "crop_y", "crop_z")(self.on_settings)

    def _use(self, doc, what, dragging=False):
        """Use the transfer function ``doc`` (``what`` names it in a message); True if used."""
        try:
            self.view.set_transfer_function(doc)
        except ViewerError as e:
            self.state.message = f"{what} not used: {e}"
            self.state.tf_doc = self.view.tf_document          # the editor shows what is in use
            return False
        if self.state.message:
            self.state.message = ""
        if not dragging:
            self.state.tf_doc = self.view.tf_document
        self._changed(dragging=bool(dragging), settled=not dragging)
        return True

    def tf_edit(self, doc, dragging=False):
        self._use(doc, "transfer function", dragging)

    def on_preset(self, preset, **_):
        if preset:
            try:
                self._use(self.view.preset(preset), f"preset '{preset}'")
            except ViewerError as e:
                self.state.message = str(e)

    def on_tf_file(self, tf_file, **_):
        if not tf_file:
            return
        f = tf_file[0] if isinstance(tf_file, list) else tf_file
        name = f.get("name", "file") if isinstance(f, dict) else "file"
        try:
            content = f.get("content") if isinstance(f, dict) else None
            doc = json.loads(content.decode("utf-8") if isinstance(content, (bytes, bytearray)) else str(content))
        except (ValueError, UnicodeDecodeError, AttributeError) as e:
            self.state.message = f"transfer function file '{name}' not used: {e}"
            return
        self._use(doc, f"transfer function file '{name}'")

    def on_settings(self, **state):
        """The render controls changed: the page's ``state`` as :class:`Settings`."""
        try:
            light_v = tuple(float(c) for c in str(state["light"]).replace(",", " ").split())
            crop = [float(state[f"crop_{a}"][i]) for i in (0, 1) for a in "xyz"]
            self.view.set_settings(Settings(shading=state["shading"], quadrature=state["quadrature"],
                                            tolerance=float(state["tolerance"]), step=float(state["step"] or 0),
                                            size=int(state["size"]), spp=int(state["spp"]),
                                            background=float(state["background"]), light=light_v,
                                            blend=state["blend"], iso=_number("iso value", state["iso"]),
                                            clip=state["clip"], clip_at=float(state["clip_at"]),
                                            clip_flip=bool(state["clip_flip"]), crop=tuple(crop)))
        except (ViewerError, ValueError, TypeError, IndexError) as e:
            self.state.message = f"settings not used: {e}"
            return
        self.state.message = ""
        self._changed(settled=True)

    def reset_camera(self):
        self.view.orbit = self.view.home
        self._changed(settled=True)

    def _changed(self, **how):
        """An edit from the page's controls: the frame loop renders it, and ``input_version``
        (the loop's version that includes it) tells the page which frames show it (a frame
        whose ``frame_version`` is at least that). Not during a drag: the page redraws its
        layout on each state change, and one per edit (30 a second) held the frames back."""
        self.frames.changed(**how)
        if not how.get("dragging"):
            self.state.input_version = self.frames.version

    def save_scene(self, path):
        try:
            xml, tf = self.view.save_scene(path, spp=self.frames.still.spp if self.frames.still else None)
        except (ViewerError, OSError) as e:
            self.state.message = f"save scene: {e}"
            return
        self.state.message = f"wrote {xml} and {tf}"

    def save_image(self, path):
        try:
            self.state.message = f"wrote {save_still(self.frames, path)}"
        except (ViewerError, OSError) as e:
            self.state.message = f"save image: {e}"

    # -- the layout ------------------------------------------------------------------------------------
    def _layout(self):
        from trame.ui.vuetify3 import SinglePageWithDrawerLayout
        from trame.widgets import client, html, rca, vuetify3 as v
        with SinglePageWithDrawerLayout(self.server, full_height=True) as layout:
            layout.title.set_text("dvr-mi view")
            with layout.toolbar:
                v.VSpacer()
                html.Div("{{ busy }}", id="busy", v_show="busy", classes="text-caption mr-4 text-medium-emphasis")
                v.VProgressCircular(indeterminate=("busy_percent < 0",), model_value=("busy_percent",), v_show="busy",
                                    id="busy-progress", size=18, width=2, classes="mr-4")
                html.Div("{{ status }}", id="status", classes="text-caption mr-4")
                v.VBtn("Reset view", id="reset", click="trame.trigger('reset_camera')", variant="tonal", classes="mr-2")
            with layout.drawer as drawer:
                drawer.width = 380
                with html.Div(classes="pa-2"):
                    _controls(html, v)
            with layout.content:
                with html.Div(style="position: relative; width: 100%; height: 100%; display: flex; "
                                    "flex-direction: column; align-items: center"):
                    html.Div("{{ message }}", id="message", v_show="message",
                             classes="text-body-2 pa-2 bg-red-darken-3", style="width: 100%")
                    with html.Div(id="view", style="width: min(100%, calc(100vh - 90px)); aspect-ratio: 1"):
                        self.image_area = rca.RemoteControlledArea(
                            name="view", display="image", event_throttle_ms=10,
                            image_style=("{ width: '100%', imageRendering: 'auto' }",))
            client.Script(open(EDITOR_JS, encoding="utf-8").read())

    def _start(self, **_):
        self.loop = asyncio.get_running_loop()
        from trame_rca.schedulers import RcaImageRenderScheduler
        from trame_rca.view_adapter import RcaViewAdapter
        # (as the area's create_view_handler, but a mouse event does not send the frame on screen
        # again: a new frame is sent when it is drawn, by _show)
        scheduler = RcaImageRenderScheduler(self.area, target_fps=60, interactive_quality=INTERACTIVE_QUALITY,
                                            still_quality=STILL_QUALITY, rca_encoder="jpeg")
        self.handler = RcaViewAdapter(self.area, self.image_area.name, scheduler=scheduler,
                                      do_schedule_render_on_interaction=False)
        self.image_area.add_view_handler(self.handler)
        self.frames.start()
        self.frames.changed(settled=True)

    async def close(self):
        """End the image stream (before the server stops)."""
        if self.handler is not None:
            await self.handler.close()


def _controls(html, v):
    """The drawer: the editor's canvas, the preset menu and file, the render controls, saving."""
    html.Canvas(id="tf-editor", width=360, height=200, tabindex="0",
                style="width: 360px; height: 200px; outline: none; cursor: crosshair")
    html.Div("drag a point; double-click adds one; click then Delete removes it; click a colour "
             "point to choose its colour", classes="text-caption mb-2")
    v.VSelect(label="Preset", v_model=("preset",), items=("presets",), density="compact", id="preset")
    v.VFileInput(label="ParaView preset (.json)", v_model=("tf_file",), accept=".json", density="compact",
                 id="tf-file")
    v.VSelect(label="Shading", v_model=("shading",), items=("['emission', 'phong']",), density="compact",
              id="shading")
    v.VSelect(label="Quadrature", v_model=("quadrature",), items=("['riemann', 'preintegrated', 'split']",),
              density="compact", id="quadrature")
    v.VTextField(label="split tolerance", v_model=("tolerance",), v_show="quadrature === 'split'",
                 density="compact", id="tolerance")
    v.VTextField(label="Step (0: the integrator's default)", v_model=("step",), density="compact", id="step")
    v.VSelect(label="Blend", v_model=("blend",), items=(repr(list(VIEW_BLENDS)),), density="compact", id="blend")
    v.VTextField(label="Iso value", v_model=("iso",), v_show="blend === 'isosurface'", density="compact", id="iso")
    v.VSelect(label="Clipping plane (normal to)", v_model=("clip",), items=(repr(list(CLIP_AXES)),), density="compact",
              id="clip")
    # (v-show on the row itself would lose to d-flex's display: flex !important)
    with html.Div(v_show="clip !== 'none'", id="clip-row"), html.Div(classes="d-flex align-center"):
        v.VSlider(v_model=("clip_at",), min=0, max=1, step=0.01, density="compact", hide_details=True, id="clip-at",
                  thumb_label=True)
        v.VCheckbox(label="flip", v_model=("clip_flip",), density="compact", hide_details=True, id="clip-flip")
    html.Div("Crop box (fractions of the volume)", classes="text-caption")
    for axis in "xyz":
        v.VRangeSlider(v_model=(f"crop_{axis}",), min=0, max=1, step=0.01, density="compact", hide_details=True,
                       label=axis, id=f"crop-{axis}", strict=True)
    v.VTextField(label="Light direction (x, y, z)", v_model=("light",), density="compact", id="light")
    v.VTextField(label="Background (linear grey)", v_model=("background",), density="compact", id="background")
    v.VSelect(label="Image size", v_model=("size",), items=("[256, 384, 512, 768, 1024]",), density="compact",
              id="size")
    v.VSelect(label="Samples per pixel (still)", v_model=("spp",), items=("[1, 2, 4, 8, 16, 32]",),
              density="compact", id="spp")
    v.VTextField(label="Scene file", v_model=("save_scene_path",), density="compact", id="scene-path")
    v.VBtn("Save scene", id="save-scene", click="trame.trigger('save_scene', [save_scene_path])", variant="tonal",
           classes="mb-2")
    v.VTextField(label="Image file (.png, .exr)", v_model=("save_image_path",), density="compact", id="image-path")
    v.VBtn("Save image", id="save-image", click="trame.trigger('save_image', [save_image_path])", variant="tonal")


def _number(name, text):
    """The number a text field holds, or a ViewerError naming the field."""
    try:
        return float(str(text).strip())
    except ValueError:
        raise ViewerError(f"{name} must be a number, got '{text}'") from None


def save_still(frames, path):
    """Write the still frame on screen (its float image: EXR as rendered, PNG as 8-bit sRGB)."""
    if frames.still_image is None:
        raise ViewerError("no still frame yet: wait for the frame to settle")
    check_folder(path)
    try:
        write_image(np.ascontiguousarray(frames.still_image, np.float32), path)
    except ValueError as e:                          # the extension
        raise ViewerError(str(e)) from None
    return path


def prepare(source, preset=None, defines=None, frame=None, component=None, bricks=None):
    """The :class:`View` of ``source``: load errors raise here, before any server starts
    (``bricks``: a :class:`dvr_mi.viewer.sources.Bricks`, the frames from resident bricks)."""
    return View(source, preset=preset, defines=defines, frame=frame, component=component, bricks=bricks)


def serve_view(view, port=0, host="127.0.0.1", open_browser=True, fps=20.0, ready=None, interrupts=None):
    """Serve ``view``'s page on ``host:port`` (0: a free port) until the process is
    interrupted; ``ready(url)`` is called once it listens (default: print the URL);
    ``interrupts``: the command's :class:`dvr_mi.core.interrupts.Interrupts`, which takes Ctrl-C back
    from the server's event loop."""
    from trame.app import get_server
    server = get_server(f"dvr-mi-view-{id(view)}", client_type="vue3")

    @server.controller.add("on_server_ready")
    def _ready(**_):
        url = f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{server.port}/"
        if interrupts is not None:
            interrupts.rearm()
        (ready or (lambda u: print(f"dvr-mi view: {u} (Ctrl-C ends it)", flush=True)))(url)
        if open_browser:
            webbrowser.open(url)

    page = Page(server, view, fps)
    argv, sys.argv = sys.argv, sys.argv[:1]         # trame reads its own options (--port, ...) from argv
    try:
        server.start(port=port, host=host, open_browser=False, show_connection_info=False,
                     disable_logging=True, timeout=0)
    finally:
        sys.argv = argv
        page.frames.stop()
        view.close()
    return 0


@dataclass(frozen=True)
class Serving:
    """How a :class:`Viewer` serves its page: on ``host``:``port`` (0: a free port), at most ``fps``
    frames a second while the input moves, in a Jupyter iframe ``height`` pixels high."""
    port: int = 0
    host: str = "127.0.0.1"
    fps: float = 20.0
    height: int = 720


class Viewer:
    """The viewer of ``source`` served from a thread of this process, for Python and Jupyter:
    ``Viewer("head.nii.gz", preset="ct-bone")`` loads (errors raise here), serves on
    127.0.0.1 (a free port, or ``port``) and returns once the page is up; ``viewer.url``;
    in a Jupyter cell the object shows the page (an iframe); :meth:`stop` ends it.
    ``view`` is its :class:`View` (the camera, transfer function and settings, which
    Python may change too: call ``viewer.frames.changed()`` after). ``serving``: ``port``,
    ``host``, ``fps``, ``height`` (:class:`Serving`)."""

    def __init__(self, source, preset=None, defines=None, frame=None, component=None, **serving):
        serving = options_of(Serving, "Viewer", serving)
        port, host, fps = serving.port, serving.host, serving.fps
        self.view = prepare(source, preset, defines, frame, component)
        self.height, self.url = serving.height, None
        up, failed = threading.Event(), []

        def run():
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            from trame.app import get_server
            self.server = get_server(f"dvr-mi-view-{id(self)}", client_type="vue3")

            @self.server.controller.add("on_server_ready")
            def _ready(**_):
                self.url = f"http://{host}:{self.server.port}/"
                self._server_loop = asyncio.get_running_loop()
                up.set()
            try:
                self.page = Page(self.server, self.view, fps)
                self.frames = self.page.frames
                self.server.start(port=port, host=host, open_browser=False, show_connection_info=False,
                                  disable_logging=True, timeout=0, thread=True)
            except Exception as e:                  # noqa: BLE001 (handed to the caller)
                failed.append(e)
                up.set()
            finally:
                loop.close()
        self._thread = threading.Thread(target=run, name="dvr-mi viewer server", daemon=True)
        self._thread.start()
        up.wait(120)
        if failed:
            raise failed[0]
        if self.url is None:
            raise RuntimeError("the viewer's server did not start within 120 s")

    def _repr_html_(self):
        return f'<iframe src="{self.url}" width="100%" height="{self.height}" style="border: 0"></iframe>'

    def stop(self):
        """End the server and the render thread."""
        self.frames.stop()
        try:
            asyncio.run_coroutine_threadsafe(self.page.close(), self._server_loop).result(10)
            asyncio.run_coroutine_threadsafe(self.server.stop(), self._server_loop).result(10)
        except Exception:                           # noqa: BLE001 (already ending)
            pass
        self._thread.join(10)
        self.view.close()


def serve(source, preset=None, defines=None, frame=None, component=None, **options):
    """:func:`prepare` then :func:`serve_view` (``options``: its own)."""
    return serve_view(prepare(source, preset, defines, frame, component), **options)
