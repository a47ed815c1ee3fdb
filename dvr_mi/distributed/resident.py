"""Bricks resident on Dask workers: each worker process keeps the scenes of the bricks it renders
(loaded once: the brick's voxels and ghost voxels, its tables, macrocells and gradients, and the
kernels compiled for it) and renders frames of them as tasks ask, with the camera, the transfer
function or the integrator changed in place.

A task names its brick by key and carries what loading it takes (the brick's scene text), so a
worker that does not hold the brick (its home worker died and Dask ran the task elsewhere) loads
it there and keeps it: the frame is the same.

A brick returns only the smallest pixel rectangle holding the pixels its rays met
(:class:`Piece`): its render masks off, before any tracing, the rays that miss its owned box
(``dvr`` with ``brick_aovs``), and the film stays the whole frame's, so the sampler's numbers
(pixel jitter, step jitter) are those of a single render.
"""
from __future__ import annotations

import gc
import time
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
from distributed import WorkerPlugin, get_worker

from ..media.bricks import read_region
from ..render.camera import CameraMove, pinhole, pixel_rectangle
from ..space.geometry import box_corners
from ..render.lights import set_lights
from .cluster import is_empty_brick, load_scene_text, worker_mitsuba

class ResidentBricks(WorkerPlugin):
    """The bricks one Dask worker holds (``bricks``: key -> :class:`BrickState`) and how often it
    loaded each (``loads``): a plugin of the worker, made there by the first task that needs it
    (:func:`held_by`), so that they live and go with the worker, and a worker that joins later
    starts with none. (Not registered through the client: a second renderer's registration
    would replace the first one's bricks.)"""

    name = "dvr-mi-resident-bricks"

    def __init__(self):
        self.bricks, self.loads = {}, Counter()


def held_by(worker) -> ResidentBricks:
    """The :class:`ResidentBricks` of a Dask ``worker`` (its plugin, made now where it has none)."""
    held = worker.plugins.get(ResidentBricks.name)
    if held is None:
        held = worker.plugins[ResidentBricks.name] = ResidentBricks()
    return held


@dataclass(frozen=True)
class Frame:
    """What one sample pass of a frame asks of every brick: the ``integrator`` (its XML element,
    the brick parameters set), the ``seed``, the camera (``camera``: a row-major 4x4 to_world,
    None: the scene's own; then ``move``: a :class:`dvr_mi.render.camera.CameraMove` of it, None: none;
    then ``angle``: a turntable turn in radians, :func:`dvr_mi.render.camera.orbit_camera`), the transfer function (``transfer_function``:
    (version, TransferFunction), None: the scene's own) and the whole volume's ``data_range``
    (lo, hi), which pre-integration tables span; ``size``: the frame's (width, height), rendered
    by a pinhole camera like the viewer's of that size with the scene camera's field of view
    and transform (None: the scene's own sensor); ``lights``: (background grey, light
    direction) as :func:`dvr_mi.render.lights.set_lights` sets them (None: the scene's)."""
    integrator: str
    seed: int
    camera: tuple = None
    angle: float = None
    transfer_function: tuple = None
    data_range: tuple = None
    move: object = None
    size: tuple = None
    lights: tuple = None


@dataclass(frozen=True)
class Sample:
    """What a brick's task asks for instead of a frame: about ``count`` of the values of the voxels
    [``lo``, ``hi``) the brick owns (a regular subsample) in a grid of ``resolution`` (what the
    viewer's histogram and relative presets read without the whole volume in one process)."""
    lo: tuple
    hi: tuple
    resolution: tuple
    count: int


@dataclass
class Piece:
    """One brick's part of one pass: ``pixels`` (h, w, 5 + k: L r, g, b, T, t_entry and the k fields
    of its blend mode, :data:`dvr_mi.rules.projection.BRICK_FIELDS`) of the frame's
    rectangle at ``offset`` (row, column), None where its rays met nothing (the background's
    piece: the whole frame's radiance, (H, W, 3)); ``side``: per axis,
    where the camera lies against the brick's owned box (-1 below, 0 within, +1 above), None for
    a camera whose rays do not all leave one point (:func:`visibility_order` then does not apply);
    ``seconds``: the brick's render on its worker (what a cost model of the bricks is fitted on)."""
    offset: tuple
    pixels: object
    side: tuple
    seconds: float = 0.0


class BrickState:
    """A brick's scene on a worker, and what it last rendered with."""

    def __init__(self, xml_text, search_path):
        import mitsuba as mi
        self.scene = load_scene_text(xml_text, search_path)
        self.sensor = self.scene.sensors()[0]
        self.params = mi.traverse(self.sensor)
        self.camera_key = next((k for k in self.params.keys() if k.endswith("to_world")), None)
        # a copy (with its inverse as loaded: rebuilt from the matrix, the inverse differs in its
        # last bits, and so would the rays): the parameter is the sensor's own transform, which
        # an update overwrites
        self.base_camera = None if self.camera_key is None else \
            type(self.params[self.camera_key])(self.params[self.camera_key])
        self.medium = next((s.interior_medium() for s in self.scene.shapes() if s.interior_medium() is not None),
                           None)
        self.base_tf = getattr(self.medium, "tf", None)
        self.tf_version = None
        self.empty = None
        self.integrators = {}
        self.lights = None
        self.sensors = {}

    def data_range(self):
        """(lo, hi) of the brick's data (None without a volume medium)."""
        return self.medium.data_range() if hasattr(self.medium, "data_range") else None

    def loaded(self):
        """What loading tells the renderer: (:meth:`data_range`, the scene's transfer function,
        None without a ``tfmedium``)."""
        return self.data_range(), self.base_tf

    def integrator(self, text):
        """The integrator of an XML element (loaded once per distinct element, the last 4 kept)."""
        import mitsuba as mi
        if text not in self.integrators:
            if len(self.integrators) >= 4:
                self.integrators.pop(next(iter(self.integrators)))
            self.integrators[text] = mi.load_string(text)
        return self.integrators[text]

    def use(self, frame: Frame):
        """Set the frame's camera and transfer function (only what changed is rebuilt)."""
        import mitsuba as mi
        if self.camera_key is not None:
            current = self.params[self.camera_key]
            self.params[self.camera_key] = type(current)(self.base_camera) if frame.camera is None else \
                type(current)(mi.ScalarTransform4f([list(r) for r in frame.camera]).matrix)
            self.params.update()
            (frame.move or CameraMove()).apply(self.scene, frame.angle or 0.0)
        version, tf = frame.transfer_function or (None, self.base_tf)
        if version != self.tf_version:
            self.medium.set_transfer_function(tf)
            self.tf_version, self.empty = version, None
        if self.empty is None:
            self.empty = is_empty_brick(self.scene)
        if self.medium is not None and hasattr(self.medium, "set_table_range"):
            self.medium.set_table_range(frame.data_range)
        if frame.lights is not None and frame.lights != self.lights:
            set_lights(self.scene, *frame.lights)
            self.lights = frame.lights

    def sized(self, size):
        """The sensor of a frame of ``size`` (:class:`Frame`), its camera the scene sensor's."""
        import mitsuba as mi
        if size is None:
            return self.sensor
        if "x_fov" not in self.params:
            raise ValueError(f"a frame of another size needs a perspective camera; the scene's is "
                             f"'{self.sensor.class_name()}'")
        size = (int(size[0]), int(size[1]))
        if size not in self.sensors:
            if len(self.sensors) >= 8:
                self.sensors.pop(next(iter(self.sensors)))
            sensor = mi.load_dict(pinhole(self.params["x_fov"][0], *size))
            self.sensors[size] = sensor, mi.traverse(sensor)
        sensor, params = self.sensors[size]
        params["to_world"] = self.sensor.world_transform()
        params.update()
        return sensor

    def sample(self, request: Sample):
        """About ``request.count`` values of the brick's owned voxels (:class:`Sample`), float32."""
        if self.medium is None or not hasattr(self.medium, "data_tensor") or request.count <= 0:
            return np.zeros(0, np.float32)
        start = read_region(request.lo, request.hi, request.resolution)[0]
        lo = [a - s for a, s in zip(request.lo, start)]
        hi = [b - s for b, s in zip(request.hi, start)]
        owned = int(np.prod([b - a for a, b in zip(lo, hi)]))
        if owned <= 0:
            return np.zeros(0, np.float32)
        step = max(1, int(np.ceil((owned / request.count) ** (1 / 3))))
        data = np.array(self.medium.data_tensor(), np.float32)              # (z, y, x, 1)
        return np.ascontiguousarray(data[lo[2]:hi[2]:step, lo[1]:hi[1]:step, lo[0]:hi[0]:step].reshape(-1))

    def render(self, frame: Frame) -> Piece:
        import mitsuba as mi
        self.use(frame)
        integrator = self.integrator(frame.integrator)
        sensor = self.sized(frame.size)
        side = self.side()
        if self.empty and not integrator.background:
            return Piece((0, 0), None, side)
        start = time.perf_counter()
        if integrator.background:                    # its radiance: all a composite reads of it
            img = np.array(mi.render(self.scene, sensor=sensor, integrator=integrator, seed=frame.seed), np.float32)
            return Piece((0, 0), np.ascontiguousarray(img[..., :3]), side, time.perf_counter() - start)
        rect = self.rectangle(sensor)
        img = integrator.render_rectangle(self.scene, sensor, frame.seed, rect)
        piece = crop(img, side)
        if piece.pixels is not None:
            piece = replace(piece, offset=(piece.offset[0] + rect[0], piece.offset[1] + rect[1]))
        return replace(piece, seconds=time.perf_counter() - start)

    def rectangle(self, sensor):
        """(row, column, height, width) of the pixels of ``sensor`` whose rays can meet the owned
        box (:func:`dvr_mi.render.camera.pixel_rectangle`; the whole frame for a camera other than
        a pinhole one, or one that has the box beside or behind it)."""
        width, height = (int(v) for v in sensor.film().crop_size())
        box = self.medium.owned_box() if self.medium is not None else None
        if box is None or sensor.class_name() != "PerspectiveCamera" or "x_fov" not in self.params:
            return 0, 0, height, width
        m = np.array(sensor.world_transform().matrix, np.float64).reshape(4, 4)
        # (a sensor of another size has the scene sensor's field of view: :meth:`sized`)
        rect = pixel_rectangle(m, float(self.params["x_fov"][0]), (width, height), box_corners(box.min, box.max))
        return (0, 0, height, width) if rect is None else rect

    def side(self):
        """Where the camera lies against the owned box, per axis of the volume's grid (its unit
        cube: a placement that flips or permutes axes keeps the bricks' order) (:class:`Piece`);
        None for a camera other than a pinhole perspective one."""
        box = self.medium.owned_box() if self.medium is not None else None
        if box is None or self.sensor.class_name() != "PerspectiveCamera":
            return None
        import mitsuba as mi
        to_unit = self.medium.world_to_unit()
        eye = np.array(self.sensor.world_transform() @ mi.ScalarPoint3f(0.0, 0.0, 0.0)).ravel()
        p = to_unit @ mi.ScalarPoint3f(eye.tolist())
        corners = np.array([list(to_unit @ mi.ScalarPoint3f(c.tolist())) for c in box_corners(box.min, box.max)])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        return tuple(-1 if p[i] < lo[i] else (1 if p[i] > hi[i] else 0) for i in range(3))


def crop(img, side):
    """The :class:`Piece` of a brick's whole-frame render: the smallest rectangle holding every
    pixel its rays met (a ray that met the brick has T < 1 or a finite entry distance).

    Worked numbers: a 4 x 4 frame met at pixels (1, 2) and (2, 1) gives offset (1, 1), 2 x 2."""
    met = (img[..., 3] < 1.0) | np.isfinite(img[..., 4]) | np.any(img[..., :3] != 0.0, axis=-1)
    rows, cols = np.flatnonzero(met.any(axis=1)), np.flatnonzero(met.any(axis=0))
    if rows.size == 0:
        return Piece((0, 0), None, side)
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return Piece((int(r0), int(c0)), np.ascontiguousarray(img[r0:r1, c0:c1]), side)


def render_resident(key, xml_text, variant, search_path, threads, frame):
    """A worker's task: the :class:`Piece` of brick ``key`` for ``frame``, the brick loaded from
    ``xml_text`` where this worker does not hold it yet (``frame`` None: load it, render nothing,
    return its data's range and transfer function, :meth:`BrickState.loaded`; a :class:`Sample`:
    its voxels' values, :meth:`BrickState.sample`)."""
    worker_mitsuba(variant, threads)
    held = held_by(get_worker())
    state = held.bricks.get(key)
    if state is None:
        state = held.bricks[key] = BrickState(xml_text, search_path)
        held.loads[key] += 1
    if frame is None:
        return state.loaded()
    return state.sample(frame) if isinstance(frame, Sample) else state.render(frame)


def loads(prefix, dask_worker=None):
    """{key: loads} of the bricks whose keys start with ``prefix`` that this worker loaded (run
    by ``client.run``, which passes ``dask_worker``)."""
    return {k: n for k, n in held_by(dask_worker).loads.items() if k.startswith(prefix)}


def release(prefix, keys=None, dask_worker=None):
    """Drop the bricks whose keys start with ``prefix`` (run on each worker by ``client.run``
    at a renderer's close, which passes ``dask_worker``), or only those of them in ``keys`` (the
    bricks given another home), and free their memory; the number dropped."""
    bricks = held_by(dask_worker).bricks
    keys = [k for k in bricks if k.startswith(prefix) and (keys is None or k in keys)]
    for k in keys:
        del bricks[k]
    if keys:
        import drjit as dr
        gc.collect()
        dr.flush_malloc_cache()
    return len(keys)


def visibility_order(grid_index, sides, counts):
    """The bricks (indices into ``grid_index``, each brick's (i, j, k) in a grid of ``counts``
    bricks per axis) in an order front to back for every ray from a point camera, from their
    ``sides`` (:class:`Piece`): along each axis a ray leaves the camera's slab of bricks and never
    comes back, so the sum over the axes of a brick's distance in slabs from the camera's slab
    grows strictly along every ray. None where a side is unknown.

    Worked numbers: 3 bricks along x, the camera above the first (sides +1, 0, -1 along x):
    the camera's slab is 1, distances 1, 0, 1: the order 1, 0, 2."""
    if any(s is None for s in sides):
        return None
    camera = []
    for axis in range(3):
        above = {idx[axis] for idx, s in zip(grid_index, sides) if s[axis] > 0}
        camera.append(len(above))
    dist = [sum(abs(idx[a] - camera[a]) for a in range(3)) for idx in grid_index]
    return sorted(range(len(grid_index)), key=lambda b: dist[b])
