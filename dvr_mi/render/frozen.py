"""Frozen frames: a frame's kernels recorded once with ``dr.freeze`` and replayed for the next
frames, without tracing Python again.

An interactive viewer renders the same scene over and over with a new camera, transfer function,
step or data of the same shape. :class:`FrozenRenderer` splits a ``dvr`` frame in two:

1. **Preparation**, on the host, each frame: the integrator's render context
   (:meth:`dvr_mi.render.integrator.DVRIntegrator.prepare_context`: the media, the step, macrocells rebuilt where the
   transfer function changed, shading). Cheap: no per-sample work, and most of it is cached.
2. **The frame**, frozen: sampler, primary rays, the march, the film. Recorded on the first call
   and replayed after, with the current inputs: the scene (Dr.Jit traverses Mitsuba's objects:
   the camera's ``to_world`` moved through ``mi.traverse``) and every Dr.Jit array of the
   prepared context (:func:`frame_inputs`).

Dr.Jit replays a recording only for inputs of the same layout; it records anew where a Python
value the kernels were traced with differs (a table of another size, another integrator
setting), so a replay never runs kernels traced for other Python values.
"""
from __future__ import annotations

import dataclasses
import gc
import types

import numpy as np
import drjit as dr
import mitsuba as mi

from ..classification.transfer_function import CompiledTransferFunction, TransferFunction
from ..core.stores import FrameStore


#: What a frame reads only while preparing on the host (never an input of its kernels; a
#: store's entries are inputs where the context holds them, as its macrocell grids).
HOST_SIDE = (np.ndarray, TransferFunction, CompiledTransferFunction, FrameStore, type, types.FunctionType, types.MethodType,
             types.BuiltinFunctionType, types.ModuleType)


def _is_texture(obj) -> bool:
    return type(obj).__module__.startswith("drjit") and type(obj).__name__.startswith("Texture")


def frame_inputs(obj) -> list:
    """The leaves of ``obj`` that a frozen frame depends on, in a stable order: Dr.Jit arrays,
    textures (and their shapes), the fields of Dr.Jit structures, Mitsuba's C++ objects (Dr.Jit
    traverses those), and the Python scalars and strings a kernel may have been traced with, with
    the lengths and keys of the containers (a change records anew). Walks lists, tuples, dicts,
    dataclasses and the attributes of plain Python objects (the render context, its media
    adapters, macrocell grids, a Python plugin's attributes); numpy arrays, functions and classes
    are host-side state read while preparing and are left out. Each object is visited once.

    Worked example: ``frame_inputs({"b": [mi.Float(1, 2), np.zeros(3)], "a": 1.5})`` is
    ``[2, "a", 1.5, "b", 2, Float([1, 2])]`` (the dict's length, its keys in order, the list's
    length; the numpy array is left out)."""
    out, seen = [], set()

    def walk(x):
        if isinstance(x, (bool, int, float, str)) or x is None:
            out.append(x)
            return
        if id(x) in seen or isinstance(x, HOST_SIDE):
            return
        seen.add(id(x))
        if dr.is_array_v(x):
            out.append(x if dr.is_jit_v(x) else repr(x))
        elif _is_texture(x):
            out.append(x)
            out.append(tuple(x.shape))
        elif hasattr(type(x), "DRJIT_STRUCT"):          # transforms, rays, ...: by field
            for name in type(x).DRJIT_STRUCT:
                walk(getattr(x, name))
        elif isinstance(x, (list, tuple)):
            out.append(len(x))
            for v in x:
                walk(v)
        elif isinstance(x, dict):
            out.append(len(x))
            for k in sorted(x, key=str):
                out.append(str(k))
                walk(x[k])
        elif dataclasses.is_dataclass(x):
            for f in dataclasses.fields(x):
                walk(getattr(x, f.name))
        elif hasattr(x, "__dict__"):
            attrs = vars(x)
            for k in sorted(attrs):
                out.append(k)
                walk(attrs[k])
        elif isinstance(x, mi.Object):
            out.append(x)
        else:                         # Mitsuba's scalar types (boxes, transforms): their values
            out.append(repr(x))
    walk(obj)
    return out


class FrozenRenderer:
    """Render frames of a ``dvr`` scene through a frozen function: the first frame (and any frame
    whose inputs change layout) traces and records; the others replay the recorded kernels.

    Between frames, change the scene as usual: the camera through ``mi.traverse(scene)`` and
    ``params.update()``, a ``tfmedium``'s ``set_transfer_function(...)``, the integrator's
    ``step_size``, or a volume's data of the same shape (as a Dr.Jit-owned tensor,
    :func:`dvr_mi.core.constants.owned_tensor`: one that maps numpy memory may be unaligned, and Dr.Jit
    records anew for it). ``render()`` returns the same image a traced :meth:`traced` frame (and
    ``mi.render(scene, seed=...)``) gives, bit for bit.

    ``integrator``: a ``dvr`` integrator to render with instead of the scene's (as
    ``mi.render(scene, integrator=...)``).

    ``n_recordings``: how often the frame was recorded: twice while only values change (Dr.Jit's
    second recording turns the inputs that changed from literals into opaque variables), again
    for a new layout (another film size, table size or scene structure) and where Mitsuba
    objects of other scenes were created or freed since (Dr.Jit traverses every live one)."""

    def __init__(self, scene, sensor=0, spp: int = 0, integrator=None):
        integrator = integrator or scene.integrator()
        if not hasattr(integrator, "prepare_context"):
            raise TypeError(f"FrozenRenderer: the scene's integrator must be 'dvr', got {integrator.class_name()}")
        self.scene, self.integrator, self.spp = scene, integrator, int(spp)
        # Dr.Jit 1.5 counts every live Mitsuba object (its instance registry) among a frozen
        # function's inputs: objects that die between frames change the inputs' layout and the
        # frame records anew. Garbage of earlier scenes goes now, before the first recording.
        gc.collect()
        self.sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        # Every object's state as after a parameter update, from the first recording on: a
        # loaded camera holds evaluated transforms, an updated one literals, and a replay needs
        # the same kind of input (else the first camera move would record again).
        params = mi.traverse(scene)
        for key in params.keys():
            params.set_dirty(key)
        params.update()
        self._ctx = None
        self._frozen = dr.freeze(self._frame, state_fn=lambda scene, seed: frame_inputs(self._ctx))

    @property
    def n_recordings(self) -> int:
        return self._frozen.n_recordings

    def prepare(self):
        """The host-side half of a frame (the render context, see the module docstring)."""
        self.integrator.use_sensor(self.scene, self.sensor)
        self._ctx = self.integrator.prepare_context(self.scene, self.sensor)

    def _frame(self, scene, seed):
        with self.integrator.prepared(self._ctx):
            return self.integrator.render(scene, self.sensor, seed=seed, spp=self.spp)

    def render(self, seed: int = 0) -> mi.TensorXf:
        """The frame for ``seed``, replayed where a recording fits (evaluated)."""
        self.prepare()
        img = self._frozen(self.scene, dr.opaque(mi.UInt32, seed))
        dr.eval(img)
        return img

    def traced(self, seed: int = 0) -> mi.TensorXf:
        """The same frame traced anew (no recording): the reference a frozen frame equals."""
        self.prepare()
        img = self._frame(self.scene, dr.opaque(mi.UInt32, seed))
        dr.eval(img)
        return img
