""":class:`View`: the object that prepares the viewer's frames (no web code).

It holds the scene (loaded once), the camera (:class:`Orbit`: a turntable about the volume's
centre and the scene's up axis, no roll), the transfer function (a ParaView preset document,
what the editor edits and Save scene writes, read with the extinction linear between its
points: :data:`dvr_mi.classification.transfer_function.BETWEEN_POINTS`), the render settings (:class:`Settings`), and
where its frames come from (:mod:`dvr_mi.viewer.sources`): the scene in this process, one frozen
renderer per (settings, image size, samples), so that a camera move or a transfer-function edit
replays recorded kernels; or the scene's volume in bricks resident on a Dask cluster.
"""
from __future__ import annotations

import math
import os
import tempfile
import threading
from dataclasses import dataclass, replace

import numpy as np
import mitsuba as mi

from ..render.camera import look_at, rotation, up_axis, volume_centre
from ..classification.transfer_function import BETWEEN_POINTS, EXTINCTION, TransferFunctionError, from_dict, to_paraview
from ..core.outputs import write_json
from .scene_file import SavedView, SceneFile, SceneFileError
from types import SimpleNamespace
from ..classification import presets
from ..volumes.files import Pick, load_volume
from ..volumes.scene import write_scene
from ..media.handoff import load_scene
from ..render.lights import set_lights
from ..rules.projection import BLENDS
from .sources import BrickFrames, FrozenFrames

SHADINGS = ("emission", "phong")
RULES = ("riemann", "preintegrated", "split")

#: The blend modes of the viewer's menu: ``dvr``'s ``blend``.
VIEW_BLENDS = BLENDS

#: The axes a clipping plane of the viewer is normal to (``none``: no plane).
CLIP_AXES = ("none", "x", "y", "z")

#: The crop box that keeps the whole volume.
WHOLE = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)

#: Histogram bins of the editor.
BINS = 128

#: Most control points the editor may send (ParaView's presets hold a few dozen).
MAX_POINTS = 512


class ViewerError(ValueError):
    """Input the viewer refuses: its message is shown in the page."""


@dataclass(frozen=True)
class Settings:
    """The render controls: ``shading`` (emission, phong), ``quadrature`` (riemann,
    preintegrated, split), ``tolerance`` (split's per-ray bound, relative), ``step`` (world
    units; 0: the integrator's default), ``size`` (the still frame's edge in pixels),
    ``spp`` (the still frame's samples per pixel), ``background`` (linear grey of the
    environment), ``light`` (the direction the light travels, world axes); ``blend`` (``dvr``'s
    blend mode) and ``iso`` (the isosurface's value, data units); ``clip`` (the axis a clipping
    plane is normal to, ``none``: none), ``clip_at`` (where along it, a fraction of the volume's
    box), ``clip_flip`` (keep the side below the plane instead of above); ``crop`` (x0, y0, z0,
    x1, y1, z1, fractions of the volume: ``dvr``'s crop box)."""
    shading: str = "emission"
    quadrature: str = "riemann"
    tolerance: float = 1e-3
    step: float = 0.0
    size: int = 512
    spp: int = 4
    background: float = 0.02
    light: tuple = (-0.5, -1.0, -0.6)
    blend: str = "composite"
    iso: float = 0.0
    clip: str = "none"
    clip_at: float = 0.5
    clip_flip: bool = False
    crop: tuple = WHOLE

    def checked(self):
        """These settings, or a :class:`ViewerError` naming the first that is wrong."""
        if self.shading not in SHADINGS:
            raise ViewerError(f"shading must be one of {', '.join(SHADINGS)}, got '{self.shading}'")
        if self.quadrature not in RULES:
            raise ViewerError(f"quadrature must be one of {', '.join(RULES)}, got '{self.quadrature}'")
        _finite("tolerance", self.tolerance, 1e-6, 0.5)
        _finite("step", self.step, 0.0, 1e9)
        _finite("background", self.background, 0.0, 1e3)
        if not (isinstance(self.size, int) and 16 <= self.size <= 4096):
            raise ViewerError(f"image size must be a whole number of pixels from 16 to 4096, got {self.size}")
        if not (isinstance(self.spp, int) and 1 <= self.spp <= 1024):
            raise ViewerError(f"samples per pixel must be from 1 to 1024, got {self.spp}")
        light = np.asarray(self.light, np.float64)
        if light.shape != (3,) or not np.all(np.isfinite(light)) or np.linalg.norm(light) == 0:
            raise ViewerError(f"light direction must be three finite numbers, not all 0, got {list(self.light)}")
        if self.blend not in VIEW_BLENDS:
            raise ViewerError(f"blend must be one of {', '.join(VIEW_BLENDS)}, got '{self.blend}'")
        _finite("iso value", self.iso, -1e30, 1e30)
        if self.clip not in CLIP_AXES:
            raise ViewerError(f"clipping plane must be one of {', '.join(CLIP_AXES)}, got '{self.clip}'")
        _finite("clipping plane position", self.clip_at, 0.0, 1.0)
        crop = np.asarray(self.crop, np.float64)
        if crop.shape != (6,) or not np.all(np.isfinite(crop)) or not all(0 <= crop[i] < crop[i + 3] <= 1 for i in range(3)):
            raise ViewerError(f"crop box must keep part of each axis (from < to, fractions from 0 to 1), "
                              f"got {list(self.crop)}")
        return self

    def cuts(self, box):
        """(``clip_planes``, ``crop``) of ``dvr`` for these settings in the volume's world ``box``
        (lo, hi), None where there is none."""
        plane = None
        if self.clip != "none":
            axis = "xyz".index(self.clip)
            lo, hi = np.asarray(box[0], np.float64), np.asarray(box[1], np.float64)
            point = (lo + hi) / 2
            point[axis] = lo[axis] + self.clip_at * (hi[axis] - lo[axis])
            normal = np.zeros(3)
            normal[axis] = -1.0 if self.clip_flip else 1.0
            plane = " ".join(f"{v:.9g}" for v in (*point, *normal))
        crop = None if tuple(self.crop) == WHOLE else " ".join(f"{v:.9g}" for v in self.crop)
        return plane, crop

    def integrator(self, base=None, box=None) -> dict:
        """The ``dvr`` integrator's properties for these settings (over ``base``, the scene's; its
        own clipping planes kept beside the viewer's; ``box``: the volume's world box, where the
        viewer's plane is placed)."""
        props = dict(base or {})
        props.update(shading=self.shading, quadrature=self.quadrature, blend=self.blend)
        if self.blend == "isosurface":
            props["iso_values"] = repr(float(self.iso))
        plane, crop = self.cuts(box) if box is not None else (None, None)
        if plane is not None:
            props["clip_planes"] = "; ".join(p for p in (props.get("clip_planes", "").strip(), plane) if p)
        if crop is not None:
            props["crop"] = crop
        if self.quadrature == "split":
            props["tolerance"] = float(self.tolerance)
        else:
            props.pop("tolerance", None)
        if self.step > 0:
            props["step_size"] = float(self.step)
        else:
            props.pop("step_size", None)
        return props


def check_folder(path):
    """A file the page asks to write goes to a folder that exists (the viewer makes none)."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ViewerError(f"folder '{folder}' does not exist")


def _finite(name, v, lo, hi):
    if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
        raise ViewerError(f"{name} must be a number from {lo:g} to {hi:g}, got {v}")


@dataclass(frozen=True)
class Orbit:
    """The camera: at ``distance`` from ``centre`` (+ ``pan``), ``azimuth`` degrees about
    ``up`` and ``elevation`` degrees over the plane perpendicular to it (clamped short of
    the poles: no roll), measured from the ``front`` direction. Worked numbers:
    ``Orbit(centre=(0, 0, 0), up=(0, 0, 1), front=(0, 1, 0), distance=10).eye()`` is
    (0, 10, 0); with ``azimuth=90`` it is (-10, 0, 0)."""
    centre: tuple
    up: tuple
    front: tuple
    distance: float
    azimuth: float = 0.0
    elevation: float = 0.0
    pan: tuple = (0.0, 0.0, 0.0)

    @classmethod
    def of(cls, m, centre):
        """The orbit of the camera-to-world matrix ``m`` (4x4) about ``centre``."""
        m = np.asarray(m, np.float64)
        up = np.array(up_axis(m[:3, 1]))
        back = m[:3, 3] - np.asarray(centre, np.float64)
        dist = float(np.linalg.norm(back)) or 1.0
        side = back - (back @ up) * up
        if np.linalg.norm(side) < 1e-9 * dist:
            side = -m[:3, 1] + (m[:3, 1] @ up) * up
        front = side / np.linalg.norm(side)
        elevation = math.degrees(math.asin(max(-1.0, min(1.0, float(back @ up) / dist))))
        return cls(tuple(map(float, centre)), tuple(map(float, up)), tuple(map(float, front)), dist, 0.0, elevation)

    def eye(self):
        u, f = np.asarray(self.up), np.asarray(self.front)
        d = rotation(u, self.azimuth) @ f
        d = math.cos(math.radians(self.elevation)) * d + math.sin(math.radians(self.elevation)) * u
        return np.asarray(self.centre) + np.asarray(self.pan) + self.distance * d

    def matrix(self):
        """4x4 float64 camera-to-world (Mitsuba's ``lookat`` of :meth:`eye`)."""
        return look_at(self.eye(), np.asarray(self.centre) + np.asarray(self.pan), self.up)

    def rotated(self, azimuth, elevation):
        return replace(self, azimuth=(self.azimuth + azimuth) % 360.0,
                       elevation=max(-89.0, min(89.0, self.elevation + elevation)))

    def panned(self, right, up, fov):
        """Slid by ``right`` and ``up`` fractions of the view's height (``fov`` degrees)."""
        m = self.matrix()
        height = 2.0 * self.distance * math.tan(math.radians(fov) / 2)
        shift = height * (-right * m[:3, 0] + up * m[:3, 1])        # column 0 is the camera's left
        return replace(self, pan=tuple(np.asarray(self.pan) + shift))

    def zoomed(self, factor):
        """Nearer by ``factor`` (> 1: closer), within 1/100 and 100 times the start."""
        return replace(self, distance=self.distance / max(min(factor, 10.0), 0.1))


class View:
    """The viewer's frames of ``source`` (a volume file or a scene ``.xml``; ``preset`` for a
    volume file, default ``auto``; ``defines``: ``-D`` values of a scene). Load errors raise
    before anything is served: :class:`dvr_mi.volumes.files.VolumeFileError`,
    :class:`SceneFileError`, :class:`dvr_mi.classification.transfer_function.TransferFunctionError`, or
    Mitsuba's own. The page's thread only sets values (the camera, the settings, a checked
    transfer function); the thread that renders applies them and renders under one lock."""

    def __init__(self, source, preset=None, defines=None, frame=None, component=None, bricks=None):
        self.lock = threading.RLock()
        self.source = source
        self._folder = tempfile.TemporaryDirectory(prefix="dvr-mi-view-")
        self.volume = None
        if source.lower().endswith(".xml"):
            if preset:
                raise ViewerError("--preset applies to a volume file, not to a scene (it sets its own)")
            if not os.path.isfile(source):
                raise SceneFileError(f"scene file '{source}' not found")
            self.file = SceneFile(source, defines)
            xml = source
        else:
            pick = Pick.of(frame, component)
            self.volume = load_volume(source, None, pick)
            xml = os.path.join(self._folder.name, "scene.xml")
            write_scene(source, self.volume, preset or "auto", xml, pick=pick)
            self.file = SceneFile(xml, defines)
        if bricks is not None:
            self.frames = BrickFrames(xml, defines, bricks)
        else:
            self.frames = FrozenFrames(mi.load_file(xml, **(defines or {})) if self.volume is None else
                                       load_scene(xml, self.volume, source, defines))   # the file is not read again
        self.scene = self.frames.scene
        try:
            self._use_scene(source, preset)
        except BaseException:
            self.close()                          # a bricked view's cluster goes too
            raise

    def _use_scene(self, source, preset):
        """The view of ``scene``: its medium, camera, settings and transfer function."""
        self.medium = next((s.interior_medium() for s in self.scene.shapes()
                            if s.interior_medium() is not None and hasattr(s.interior_medium(), "set_transfer_function")),
                           None)
        if self.medium is None:
            raise SceneFileError(f"{source}: the viewer needs a scene with a tfmedium (its transfer function "
                                 "is what it edits)")
        if self.scene.integrator().class_name() != "DVRIntegrator" and not hasattr(self.scene.integrator(),
                                                                                   "prepare_context"):
            raise SceneFileError(f"{source}: the viewer renders with the 'dvr' integrator; the scene's is "
                                 f"'{self.scene.integrator().class_name()}'")
        self.units = getattr(self.volume, "units", "") or ""
        self.base_integrator = {k: v for k, v in self.file.properties(self.file.element("integrator", "dvr")).items()
                                if k not in ("shading", "quadrature", "tolerance", "step_size", "blend", "iso_values")
                                and not (k in ("clip_planes", "crop", "window") and not str(v).strip())}
        sensor = self.scene.sensors()[0]
        sp = mi.traverse(sensor)
        self.fov = float(sp["x_fov"][0]) if "x_fov" in sp else 30.0
        m = np.array(sp["to_world"].matrix, np.float64).reshape(4, 4)
        self.home = Orbit.of(m, volume_centre(self.scene))
        self.orbit = self.home
        self.data_range = self.frames.data_range(self.medium)
        self.settings = self._settings_of_scene()
        self.presets = presets.names() if self.volume is not None else [n for n in presets.names() if n != "auto"]
        if self.volume is not None:
            self.tf_document = presets.document_for(preset or "auto", self.volume)
        else:
            self.tf_document = to_paraview(self.medium.tf, "scene")
        self._pending_tf, self._lights = None, (self.settings.background, self.settings.light)
        self.set_transfer_function(self.tf_document)
        #: The volume's world box (lo, hi): where the viewer's clipping plane is placed.
        bbox = self.medium.bbox()
        self.box = (list(bbox.min), list(bbox.max))

    # -- the scene's own settings ----------------------------------------------------------------
    def _settings_of_scene(self):
        props = self.file.properties(self.file.element("integrator", "dvr"))
        params = mi.traverse(self.scene)
        env = next((k for k in params.keys() if k.endswith("radiance.value")), None)
        background = float(np.mean(np.array(params[env]))) if env else 0.02
        film = self.scene.sensors()[0].film()
        spp = self.scene.sensors()[0].sampler().sample_count()
        isos = str(props.get("iso_values", "")).replace(",", " ").split()
        return Settings(shading=props.get("shading", "emission"), quadrature=props.get("quadrature", "riemann"),
                        tolerance=float(props.get("tolerance", 1e-3)), step=float(props.get("step_size", 0.0)),
                        size=int(film.size()[0]), spp=int(spp), background=background,
                        light=tuple(self._light_direction() or (-0.5, -1.0, -0.6)),
                        blend=props.get("blend", "composite"),
                        iso=float(isos[0]) if isos else float(np.mean(self.data_range)))

    def _light_direction(self):
        for e in self.scene.emitters():
            if e.class_name() == "DirectionalEmitter":
                m = np.array(mi.traverse(e)["to_world"].matrix, np.float64).reshape(4, 4)
                return tuple(float(v) for v in m[:3, 2])
        return None

    # -- what the page changes --------------------------------------------------------------------
    def set_transfer_function(self, document):
        """Use the ParaView preset ``document`` (a dict or a one-element list) from the next
        frame on: checked here (points in range, at most :data:`MAX_POINTS`), given to the
        medium by the thread that renders (so that the page's thread never waits for a frame:
        the newest edit wins). Raises :class:`ViewerError` with the reason; the transfer function
        in use stays."""
        doc = document[0] if isinstance(document, list) and len(document) == 1 else document
        if not isinstance(doc, dict):
            raise ViewerError("transfer function: expected a ParaView preset (an object with RGBPoints and Points)")
        for key, width in (("RGBPoints", 4), ("Points", 4)):
            values = doc.get(key)
            if not isinstance(values, list) or not values or len(values) % width:
                raise ViewerError(f"transfer function: '{key}' must be a flat list of rows of {width} numbers")
            if len(values) // width > MAX_POINTS:
                raise ViewerError(f"transfer function: {len(values) // width} points in '{key}'; at most {MAX_POINTS}")
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise ViewerError(f"transfer function: '{key}' holds a value that is not a finite number")
        lo, hi = self.data_range
        span = max(hi - lo, 1e-30)
        xs = doc["RGBPoints"][::4] + doc["Points"][::4]
        if min(xs) < lo - 10 * span or max(xs) > hi + 10 * span:
            raise ViewerError(f"transfer function: its points ({min(xs):g} to {max(xs):g}) lie far outside the "
                              f"data's range ({lo:g} to {hi:g}{' ' + self.units if self.units else ''})")
        # the editor's points are the transfer function's: extinction linear between them
        doc = {**doc, BETWEEN_POINTS: EXTINCTION}
        try:
            tf = from_dict([doc], source="from the page")
        except TransferFunctionError as e:
            raise ViewerError(str(e)) from None
        self._pending_tf = tf
        self.tf_document = [doc]

    def preset(self, name):
        """The ParaView document of preset ``name`` for this volume (not yet in use)."""
        if name not in self.presets:
            raise ViewerError(f"unknown preset '{name}'; choose from {', '.join(self.presets)}")
        # a scene's medium: its data is the volume (for the foreground of a relative preset)
        volume = self.volume or SimpleNamespace(array=self.frames.values(self.medium))
        return presets.document_for(name, volume)

    def set_settings(self, settings: Settings):
        """Use ``settings`` (checked: :class:`ViewerError`) from the next frame on."""
        self.settings = settings.checked()

    def _apply(self):
        """What the page changed since the last frame, given to the scene (the thread that
        renders, under the lock): the newest transfer function, the background and light."""
        tf, self._pending_tf = self._pending_tf, None
        if tf is not None:
            self.medium.set_transfer_function(tf)
        lights = (self.settings.background, self.settings.light)
        if lights != self._lights:
            set_lights(self.scene, self.settings.background, self.settings.light)
            self._lights = lights

    # -- histogram --------------------------------------------------------------------------------
    def histogram(self, bins=BINS):
        """(bin edges, log10(1 + count)) of the data, on a sample of at most 2M voxels."""
        values = presets.sample(self.frames.values(self.medium))
        counts, edges = np.histogram(values, bins=bins, range=self.data_range if self.data_range[1] > self.data_range[0]
                                     else None)
        return edges.tolist(), np.log10(1.0 + counts).tolist()

    # -- frames -----------------------------------------------------------------------------------
    def integrator_properties(self, settings):
        """The ``dvr`` integrator's properties of ``settings`` (over the scene's)."""
        return settings.integrator(self.base_integrator, self.box)

    def integrator_of(self, settings):
        """The ``dvr`` integrator of ``settings`` (a :class:`ViewerError` names a wrong parameter)."""
        try:
            return mi.load_dict({"type": "dvr", **self.integrator_properties(settings)})
        except Exception as e:                   # noqa: BLE001 (the plugin's message says which parameter)
            raise ViewerError(str(e).splitlines()[-1]) from None

    def render(self, size=None, spp=1, seed=0, quadrature=None, parts=None, progress=None):
        """The frame (float32 numpy (size, size, 3), linear RGB) at the current camera, transfer
        function and settings (``quadrature``: another rule for this frame only), from
        ``frames`` (:mod:`dvr_mi.viewer.sources`). ``parts``: in that many launches (the same
        image bit for bit), with ``progress(done, total, unit)`` after each; None: the frozen frame."""
        with self.lock:
            self._apply()
            settings = self.settings if quadrature is None else replace(self.settings, quadrature=quadrature)
            return self.frames.render(self, settings, int(size or settings.size), int(spp), seed, parts, progress)

    def notice(self):
        """What the page should say about the frames since the last call ('' : nothing)."""
        return self.frames.notice()

    def where(self):
        """Where the frames are rendered, for the status line ('' : here)."""
        return self.frames.where()

    @property
    def recordings(self):
        """Frozen recordings made so far (each renderer's, those dropped included), for the
        kernel-reuse checks."""
        return self.frames.recordings

    # -- saving -----------------------------------------------------------------------------------
    def save_scene(self, path, spp=None, seed=0):
        """Write the scene (``path``, .xml) and its transfer function as a ParaView preset beside
        it (``<name>.tf.json``): ``dvr-mi render path`` renders the still frame of the current
        view (its size, rule, ``spp`` and seed 0). Returns (xml path, tf path)."""
        if not path.lower().endswith(".xml"):
            raise ViewerError(f"'{path}' is not an .xml file")
        check_folder(path)
        with self.lock:
            self._apply()
            s = self.settings
            tf_path = os.path.splitext(os.path.abspath(path))[0] + ".tf.json"
            write_json(tf_path, self.tf_document)
            self.file.write(path, SavedView(self.orbit.matrix().tolist(), self.fov, s.size, int(spp or s.spp),
                                            s.integrator(self.base_integrator, self.box), tf_path, [s.background] * 3,
                                            s.light))
        return path, tf_path

    def close(self):
        self.frames.close()
        self._folder.cleanup()
