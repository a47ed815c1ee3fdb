"""Where the viewer's frames come from: :class:`FrozenFrames` (the scene in this process, its
frames replayed from recorded kernels) or :class:`BrickFrames` (the scene's volume in bricks
resident on a Dask cluster, :class:`dvr_mi.distributed.bricked.BrickedRenderer`). Each takes a
:class:`dvr_mi.viewer.view.View`'s camera, transfer function and settings and gives the frame;
the view itself holds no renderer.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import mitsuba as mi

from ..render.camera import pinhole
from ..render.frozen import FrozenRenderer

#: Renderers (and integrators) kept: a plane dragged through the volume makes one per position.
MAX_RENDERERS = 8


def _bound(kept, most=MAX_RENDERERS):
    """Drop the oldest entries of the dict ``kept`` beyond ``most``; the recordings they made."""
    dropped = 0
    while len(kept) > most:
        old = kept.pop(next(iter(kept)))
        dropped += getattr(old, "n_recordings", 0)
    return dropped


def integrator_key(settings):
    """What of :class:`dvr_mi.viewer.view.Settings` the integrator reads (the rest: the film and lights)."""
    return replace(settings, size=0, spp=0, background=0.0, light=(0.0, 0.0, 1.0))


class FrozenFrames:
    """The frames of the view's own scene: one :class:`dvr_mi.render.frozen.FrozenRenderer` per
    (settings, image size, samples), so that a camera move or a transfer-function edit replays
    recorded kernels and only a new setting or size records."""

    def __init__(self, scene):
        self.scene = scene
        self._sensors, self._renderers, self._integrators, self._sensor_params = {}, {}, {}, {}
        self.retired_recordings = 0

    def _renderer(self, view, size, spp, settings):
        key = integrator_key(settings)
        if key not in self._integrators:
            self._integrators[key] = view.integrator_of(settings)
            _bound(self._integrators)
        if size not in self._sensors:
            self._sensors[size] = mi.load_dict(pinhole(view.fov, size, size, spp, view.orbit.matrix()))
        rkey = (key, size, spp)
        if rkey not in self._renderers:
            self._renderers[rkey] = FrozenRenderer(self.scene, self._sensors[size], spp, self._integrators[key])
            self.retired_recordings += _bound(self._renderers)
        return self._renderers[rkey], self._sensors[size]

    def render(self, view, settings, size, spp, seed=0, parts=None, progress=None):
        """The frame (float32 (size, size, 3)) at the view's camera: the frozen frame, or in
        ``parts`` launches (:meth:`dvr_mi.render.integrator.DVRIntegrator.render_parts`, the same image)."""
        renderer, sensor = self._renderer(view, size, spp, settings)
        params = self._sensor_params.get(sensor)        # by the sensor itself, which the key holds
        if params is None:
            params = self._sensor_params[sensor] = mi.traverse(sensor)
        params["to_world"] = mi.Transform4f(mi.ScalarTransform4f(view.orbit.matrix().tolist()))
        params.update()
        if parts:
            img = renderer.integrator.render_parts(self.scene, sensor, seed=seed, spp=spp, parts=parts,
                                                   progress=progress)
        else:
            img = renderer.render(seed)
        return np.array(img, np.float32)[..., :3]

    def data_range(self, medium):
        """(lo, hi) of the volume's data."""
        return medium.data_range()

    def values(self, medium):
        """The volume's values (what the histogram and relative presets read)."""
        return np.array(medium.data_tensor(), np.float32).reshape(-1)

    @property
    def recordings(self):
        """Frozen recordings made so far (each renderer's, those dropped included)."""
        return self.retired_recordings + sum(r.n_recordings for r in self._renderers.values())

    def notice(self):
        """What the page should be told since the last call ('' : nothing)."""
        return ""

    def where(self):
        """Where the frames are rendered ('' : in this process)."""
        return ""

    def close(self):
        self._renderers.clear()


@dataclass(frozen=True)
class Bricks:
    """The viewer on resident bricks: ``count`` bricks on ``cluster`` (a Dask client, a scheduler's
    address, or a number of local worker processes; None: the core count)."""
    count: int
    cluster: object = None


class BrickFrames:
    """The frames of a scene whose volume lives in bricks on a Dask cluster: each frame sends the
    camera, the transfer function, the integrator's settings and the lights to the bricks, which
    render their pixel rectangles of the frame's size (small while dragging: small frames are
    cheap); the composite is the single render's without early termination. ``scene``: the
    scene file, ``defines`` its ``-D`` values. ``scene`` is the background brick's scene
    (the camera, lights and the volume's box, not its voxels) for the view to read."""

    def __init__(self, scene, defines, bricks: Bricks):
        from ..distributed.bricked import BrickedRenderer
        from ..distributed.cluster import load_scene_text
        self.renderer = BrickedRenderer(scene, bricks.count, bricks.cluster, defines=dict(defines or {}))
        try:
            self.scene = load_scene_text(self.renderer.texts[-1], self.renderer.plan.search_path)
        except BaseException:
            self.renderer.close()
            raise
        self._tf, self._moves, self._values = None, 0, None

    def render(self, view, settings, size, spp, seed=0, parts=None, progress=None):
        """The frame (float32 (size, size, 3)) composited from the bricks (``progress`` is called
        as their tasks end, and may give the frame up by raising; ``parts`` does not apply)."""
        r = self.renderer
        tf = view.medium.tf
        if tf is not self._tf:
            r.set_transfer_function(tf)
            self._tf = tf
        r.reset_integrator()
        r.set_integrator(**view.integrator_properties(settings))
        r.set_camera(to_world=view.orbit.matrix())
        r.set_lights(settings.background, settings.light)
        return r.render(spp=spp, seed=seed, progress=progress, size=(size, size))

    def data_range(self, medium):
        """(lo, hi) of the whole volume's data (gathered when the bricks loaded)."""
        return self.renderer.data_range

    def values(self, medium):
        """A regular subsample of the whole volume's values, gathered from the bricks once (the
        histogram and each relative preset read it; the bricks' data do not change)."""
        if self._values is None:
            self._values = self.renderer.data_sample()
        return self._values

    @property
    def recordings(self):
        return 0

    def where(self):
        """The bricks and the workers that hold them, e.g. '16 bricks on 8 Dask workers'."""
        n, workers = len(self.renderer.bricks), len(set(self.renderer.homes.values()))
        return f"{n} brick{'s' if n > 1 else ''} on {workers} Dask worker{'s' if workers > 1 else ''}"

    def notice(self):
        """A line for the page where a brick's worker was lost since the last call ('' : none)."""
        moves = self.renderer.moves[self._moves:]
        self._moves += len(moves)
        if not moves:
            return ""
        gone = sorted({old for _, old, _ in moves})
        return (f"a Dask worker left ({', '.join(gone)}): {len(moves)} brick{'s' if len(moves) > 1 else ''} "
                f"loaded again on {', '.join(sorted({new for _, _, new in moves}))}")

    def close(self):
        self.renderer.close()
