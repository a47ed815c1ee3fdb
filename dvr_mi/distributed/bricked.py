"""A scene rendered sort-last on Dask, its bricks resident on the workers: :class:`BrickedRenderer`.

    with BrickedRenderer("scenes/ct_head.xml", bricks=8, defines={"res": "256"}) as r:
        first = r.render()
        r.set_camera(angle=0.5)                      # a turntable turn: no brick is reloaded
        r.set_transfer_function("scenes/tf/ct_bone_skin.json")
        r.set_integrator(quadrature="split", tolerance=1e-3)
        second = r.render(spp=4)

Each brick (and the background, a brick that owns nothing) has a home worker, where it is loaded
once (:mod:`dvr_mi.distributed.resident`) and where each frame's task for it runs; a frame sends only what
changed (the camera, the transfer function, the integrator's parameters) and gets back each
brick's pixel rectangle. A home that is gone (a worker that died) is given to the live worker
with the fewest bricks before the next frame; a task that was running there is run again
elsewhere by Dask, which loads the brick for it. Once two frames have been timed, bricks are
swapped between workers by their measured render times (:mod:`dvr_mi.distributed.balance`), so
that a frame does not wait on the worker that holds the bricks nearest the camera. The pieces are composited 'over' in visibility
order (:func:`composite_pieces`), a projection's reduced (``max``, ``min``, sums:
:mod:`dvr_mi.distributed.blends`): equal to a single render to float32 round-off.
"""
from __future__ import annotations

import contextlib
import time
import uuid
from collections import Counter, deque
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from ..media.bricks import layout, split_counts
from .balance import balanced
from .blends import combine, reduces
from ..rules.projection import BRICK_FIELDS, iso_values_outside, parse_window
from .cluster import (MAX_LOST_WORKERS, MEMORY_HINT, DistributedRenderError, RenderOptions, ScenePlan, TaskError,
                      cluster_client, composite, render_frames, run_each, task_failure, threads_per_task,
                      worker_mitsuba)
from ..core.errors import error_line
from ..core.params import finite_numbers, options_of
from .resident import Frame, Sample, render_resident, release, visibility_order
from ..volumes.files import volume_header
from ..classification.transfer_function import load_transfer_function

#: A swap of bricks between workers is made where the frames' time it saves repays the two
#: bricks' reloads within this many frames (small frames while dragging a large volume: none).
PAYBACK_FRAMES = 20

#: The brick that owns no voxel: its render is the background alone.
NO_VOXELS = "0 0 0 0 0 0"


class BrickingWarning(UserWarning):
    """A bricked render that could not be split (it ran as one task)."""

#: The dvr parameters every brick renders with (its own part of each ray, front to back: the
#: pieces' compositing gives the same image for either order the scene asks for).
BRICK_PARAMS = {"brick_aovs": ("boolean", "true"), "termination": ("float", "1"),
                "compositing": ("string", "front_to_back")}


def xml_param(name, value):
    """(tag, text) of an integrator parameter from a Python value.

    >>> xml_param("tolerance", 1e-3), xml_param("jitter", False), xml_param("max_steps", 9)
    (('float', '0.001'), ('boolean', 'false'), ('integer', '9'))
    """
    if isinstance(value, bool):
        return "boolean", "true" if value else "false"
    if isinstance(value, int):
        return "integer", str(value)
    if isinstance(value, float):
        return "float", repr(value)
    if isinstance(value, str):
        return "string", value
    raise DistributedRenderError(f"integrator parameter '{name}': {value!r} is not a bool, int, float or str")


class BrickedRenderer:
    """The bricks of a scene's ``tfmedium`` volume file resident on a Dask cluster (module
    docstring). ``scene``: a scene XML file; ``cluster``: a Dask client, a scheduler's address or
    a number of worker processes started here and closed by :meth:`close`
    (:func:`dvr_mi.distributed.cluster.cluster_client`); ``options``: ``defines`` (the scene's
    ``<default>`` values), ``variant``, and ``spp`` and ``seed``, the defaults of :meth:`render`
    (:class:`dvr_mi.distributed.cluster.RenderOptions`); ``task``: what runs a brick's frame on
    a worker (:func:`dvr_mi.distributed.resident.render_resident`; tests wrap it)."""

    def __init__(self, scene, bricks, cluster=None, task=render_resident, **options):
        options = options_of(RenderOptions, "BrickedRenderer", options)
        worker_mitsuba(options.variant, 0)
        self.variant, self.spp, self.seed, self.task = options.variant, options.spp, options.seed, task
        self.plan = plan = ScenePlan(scene, options.defines)
        plan.integrator()
        plan.volume_medium()
        plan.check_film()
        try:
            resolution = volume_header(plan.volume_file(), plan.medium_value("series")).resolution
        except Exception as e:                      # noqa: BLE001: reported as a single render reports it
            local = plan.diagnose()
            raise DistributedRenderError(error_line(local if local is not None else e)) from e
        self.resolution = tuple(int(v) for v in resolution)
        self.bricks = layout(int(bricks), resolution)
        self.counts = split_counts(int(bricks), resolution)
        self.texts = [plan.text(BRICK_PARAMS, {"brick": ("string", b.spec)}, samples=1) for b in self.bricks] + \
            [plan.text(BRICK_PARAMS, {"brick": ("string", NO_VOXELS)}, samples=1)]
        self.names = [f"brick {b.index} (voxels {list(b.lo)}..{list(b.hi)})" for b in self.bricks] + ["the background"]
        self.prefix = f"dvr-{uuid.uuid4().hex}-"
        self.integrator_params = {}
        self.camera, self.angle, self.move, self.tf, self._tf_versions = None, None, None, None, 0
        self.lights = None
        #: (brick name, the worker it left, its new home) of each brick given a new home
        self.moves = []
        self._stack = contextlib.ExitStack()
        self.client = self._stack.enter_context(cluster_client(cluster))
        self.threads = threads_per_task(self.client)
        self.homes = {}
        #: each brick's render seconds (a frame's passes summed; the least of its last three
        #: frames at its home)
        self.costs = {}
        self._recent, self._moved, self._timed = {}, set(), 0
        #: how many bricks were given another home to balance the workers' times
        self.balance_moves = 0
        try:
            self._rehome()
            # load every brick now, where it lives (the first frame then only compiles); the
            # whole volume's data range, which pre-integration tables span
            start = time.perf_counter()
            loaded = self._run(None, "loading")[0]
            # a brick's load, about: the workers load theirs side by side
            self.load_seconds = (time.perf_counter() - start) * len(set(self.homes.values())) / len(self.texts)
            ranges = [r for r, _ in loaded if r is not None]
            self.data_range = (min(r[0] for r in ranges), max(r[1] for r in ranges)) if ranges else None
            self.scene_tf = loaded[-1][1]             # the background's: the scene's own
        except BaseException:
            self.close()
            raise

    # -- what a frame uses ---------------------------------------------------------------------
    def set_camera(self, to_world=None, angle=None, move=None):
        """The camera of the next frames: ``to_world`` (a 4x4 matrix or mi.ScalarTransform4f;
        None: the scene's), moved by ``move`` (a :class:`dvr_mi.render.camera.CameraMove`; None: not
        moved), then turned by ``angle`` radians about the scene's up axis through the volume's
        centre (a turntable; None: not turned)."""
        if to_world is not None:
            m = np.array(getattr(to_world, "matrix", to_world), np.float64).reshape(4, 4)
            to_world = tuple(tuple(float(v) for v in row) for row in m)
        self.camera, self.angle, self.move = to_world, angle, move

    def set_transfer_function(self, tf):
        """The transfer function of the next frames: a TransferFunction, a .json file or inline
        text (checked here); None: the scene's own."""
        if tf is not None and not hasattr(tf, "max_sigma"):
            tf = load_transfer_function(tf, resolve=self.plan.resolve)
        # a new version each time (a worker rebuilds only when the version it holds differs)
        self._tf_versions += 1
        self.tf = None if tf is None else (self._tf_versions, tf)

    def set_integrator(self, **params):
        """The dvr parameters of the next frames, over the scene's (``step_size=0.5``,
        ``quadrature="split"``, ``tolerance=1e-3``; a value None drops an earlier setting)."""
        for name, value in params.items():
            if value is None:
                self.integrator_params.pop(name, None)
            else:
                self.integrator_params[name] = xml_param(name, value)

    def set_lights(self, background, direction):
        """The lights of the next frames: the constant environment's grey ``background`` and the
        directional lights' ``direction`` (:func:`dvr_mi.render.lights.set_lights`)."""
        self.lights = (float(background), tuple(float(v) for v in direction))

    def reset_integrator(self):
        """Drop every :meth:`set_integrator` setting: the scene's integrator again."""
        self.integrator_params = {}

    def integrator_text(self, background):
        """The dvr integrator's XML element for a brick (``background``: the background's)."""
        root = ET.fromstring(self.plan.text({**self.integrator_params, **BRICK_PARAMS,
                                             "background": ("boolean", "true" if background else "false")}))
        node = next(root.iter("integrator"))
        node.set("version", root.get("version", "3.0.0"))
        return ET.tostring(node, encoding="unicode")

    # -- frames --------------------------------------------------------------------------------
    def render(self, spp=None, seed=None, progress=None, size=None):
        """One frame (H, W, 3) float32: a composite per sample pass (box filter: a pass's pixel is
        one ray, as in a single render's passes), averaged; ``progress(done, total, "bricks")``
        is called as the bricks' tasks finish; ``size``: (width, height) of a frame of another
        size than the scene's film (:class:`dvr_mi.distributed.resident.Frame`)."""
        passes = self.pieces(spp, seed, progress, size)
        return np.mean([self.whole(p) for p in passes], axis=0).astype(np.float32)

    def whole(self, pieces):
        """One pass's frame from its bricks' pieces (the background's last): composited 'over'
        (:func:`composite_pieces`), or, for a projection, reduced (:func:`dvr_mi.distributed.blends.combine`)."""
        setting = self.integrator_strings()
        blend = setting.get("blend", "composite")
        if blend not in BRICK_FIELDS or not reduces(blend):
            return composite_pieces(pieces[:-1], pieces[-1], self._grid_index(), self.counts)
        window = parse_window(setting["window"]) if setting.get("window") is not None else None
        return combine(pieces[:-1], pieces[-1], blend, window, self.tf[1] if self.tf else self.scene_tf)

    def integrator_strings(self):
        """The string parameters of the bricks' integrator: {name: value}."""
        return {e.get("name"): e.get("value") for e in ET.fromstring(self.integrator_text(False)) if e.tag == "string"}

    def check_iso_values(self):
        """A DistributedRenderError where an iso value lies outside the whole volume's data (a
        brick checks none: its own data are a part)."""
        text = self.integrator_strings().get("iso_values")
        if text is None or self.data_range is None:
            return
        complaint = iso_values_outside(finite_numbers(text) or [], self.data_range)
        if complaint:
            raise DistributedRenderError(complaint)

    def pieces(self, spp=None, seed=None, progress=None, size=None):
        """The bricks' :class:`dvr_mi.distributed.resident.Piece` s of a frame, per sample pass (the
        background's last): what :meth:`render` composites (the rectangles: the pixels each
        brick traced)."""
        self.check_iso_values()
        spp = spp or self.spp or self.plan.sample_count()
        seed = self.seed if seed is None else seed
        bricks, background = self.integrator_text(False), self.integrator_text(True)
        size = None if size is None else (int(size[0]), int(size[1]))
        frames = [[Frame(background if i == len(self.texts) - 1 else bricks, seed * spp + p, self.camera, self.angle,
                         self.tf, self.data_range, self.move, size, self.lights) for i in range(len(self.texts))]
                  for p in range(spp)]
        passes = self._run(frames, "pass", progress, balance=True)
        for k in range(len(self.texts)):
            if k in self._moved:                    # its first render there touches its pages afresh
                self._moved.discard(k)
                continue
            recent = self._recent.setdefault(k, deque(maxlen=3))
            recent.append(sum(p[k].seconds for p in passes))
            self.costs[k] = min(recent)            # another process's work only ever adds to a time
        self._timed += 1
        return passes

    def _balance(self):
        """Swap bricks between the workers by their measured times (:func:`dvr_mi.distributed.balance.balanced`;
        the background moves alone), once two frames have been timed (the first compiles), where
        a swap's gain repays its reloads within :data:`PAYBACK_FRAMES` frames: each brick that
        moves is dropped from its old home now, before its new home loads it, so that no worker
        holds more bricks than before. Called with every home live (:meth:`_rehome`)."""
        if self._timed < 2:
            return
        background = len(self.texts) - 1
        homes, _ = balanced(self.costs, self.homes, movable={background},
                            least=max(0.01, self.load_seconds / PAYBACK_FRAMES))
        moved = {k for k, w in self.homes.items() if homes[k] != w}
        drops = {}
        for k in moved - {background}:
            drops.setdefault(self.homes[k], []).append(self.prefix + str(k))
        for w, keys in drops.items():
            self.client.run(release, self.prefix, keys, workers=[w], on_error="ignore")
        for k in moved:
            self._recent.pop(k, None)
        self._moved |= moved
        self.balance_moves += len(moved)
        self.homes = homes

    def data_sample(self, count=2_000_000):
        """About ``count`` values of the whole volume's voxels, a regular subsample of each brick's
        own (float32): what a histogram of the volume is drawn from without the volume in this
        process."""
        voxels = [int(np.prod(np.subtract(b.hi, b.lo))) for b in self.bricks]
        n = max(1, sum(voxels))
        requests = [Sample(b.lo, b.hi, self.resolution, int(np.ceil(count * v / n))) for b, v in zip(self.bricks, voxels)]
        values = self._run([requests + [Sample((0, 0, 0), (0, 0, 0), self.resolution, 0)]], "sample")[0]
        return np.concatenate(values).astype(np.float32)

    def _grid_index(self):
        a, b, _ = self.counts
        return [(i % a, (i // a) % b, i // (a * b)) for i in range(len(self.bricks))]

    def _rehome(self):
        """Give each brick without a live home the live worker with the fewest bricks, the bricks
        taken in a checkerboard order (:func:`checkerboard`), so that a worker's bricks lie
        spread through the volume rather than on one side of it: near and far bricks, which
        the camera sees at different sizes, shared out."""
        live = sorted(self.client.scheduler_info()["workers"])
        if not live:                                # between a worker's death and its restart
            with contextlib.suppress(TimeoutError):
                self.client.wait_for_workers(1, timeout=60)
            live = sorted(self.client.scheduler_info()["workers"])
        if not live:
            raise DistributedRenderError("the Dask cluster has no workers (none came within 60 s)")
        load = {w: 0 for w in live}
        left = {}
        for k, w in list(self.homes.items()):
            if w in load:
                load[w] += 1
            else:
                left[k] = self.homes.pop(k)
        for k in checkerboard(self._grid_index(), len(live)) + [len(self.texts) - 1]:
            if k not in self.homes:
                self.homes[k] = min(live, key=lambda w: (load[w], live.index(w)))
                load[self.homes[k]] += 1
                if k in left:
                    self.moves.append((self.names[k], left[k], self.homes[k]))

    def _run(self, frames, what, progress=None, balance=False):
        """Each brick's task of each pass in ``frames`` (None: load the bricks), at its home, in one
        Dask task a worker (:func:`dvr_mi.distributed.cluster.run_each`: its bricks, every pass):
        [[result of each brick] per pass]. The bricks of a task whose home dies are sent to their
        new homes (:meth:`_rehome`; Dask leaves a pinned task that lost its worker pending), at
        most :data:`dvr_mi.distributed.cluster.MAX_LOST_WORKERS` times a brick. ``balance``: the
        bricks balanced between the workers first (:meth:`_balance`). Each task's results are
        fetched as soon as it ends, while the others still run: the first workers' pieces travel
        while the last one renders."""
        from distributed import wait
        self._rehome()
        if balance:
            self._balance()
        n = len(self.texts)
        passes = frames if frames is not None else [[None] * n]
        jobs = [(p, k) for p in range(len(passes)) for k in range(n)]
        tasks = self._send(jobs, passes)
        lost, fetched = Counter(), {}
        while True:
            running = [f for f in tasks if f not in fetched]
            try:
                wait(running, timeout=0.25 if progress else 1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                pass
            ended = [f for f in running if f.status == "finished"]
            try:
                fetched.update(zip(ended, self.client.gather(ended) if ended else ()))
            except Exception:                           # noqa: BLE001 (_gather names the failure)
                break
            if len(fetched) == len(tasks) or any(f.done() and f.status != "finished" for f in running):
                break                                   # all in, or one failed (named by _gather)
            if progress is not None:
                progress(sum(len(tasks[f]) for f in fetched), len(jobs), "bricks")
            if ended:
                continue
            live = set(self.client.scheduler_info()["workers"])
            gone = {k for k, w in self.homes.items() if w not in live}
            if not gone:
                continue
            self._rehome()
            again = []
            for fut, js in list(tasks.items()):
                if fut.status == "pending" and any(k in gone for _, k in js):
                    for p, k in js:
                        lost[k] += k in gone
                        if lost[k] > MAX_LOST_WORKERS:
                            for f in tasks:
                                f.cancel()
                            raise DistributedRenderError(f"{self.names[k]}, {what} {p}: its worker died {lost[k]} "
                                                         f"times ({MEMORY_HINT})")
                    fut.cancel()
                    again += tasks.pop(fut)
            tasks.update(self._send(again, passes))
        return self._gather(tasks, fetched, what, len(passes))

    def _send(self, jobs, passes):
        """Submit the (pass, brick) ``jobs``, one task for each home's: {future: its jobs}."""
        by_home, tasks = {}, {}
        for p, k in jobs:
            by_home.setdefault(self.homes[k], []).append((p, k))
        for home, mine in by_home.items():
            calls = [(self.prefix + str(k), self.texts[k], self.variant, self.plan.search_path, self.threads,
                      passes[p][k]) for p, k in mine]
            tasks[self.client.submit(run_each, self.task, calls, workers=[home], allow_other_workers=True,
                                     pure=False)] = mine
        return tasks

    def _gather(self, tasks, fetched, what, count):
        """The results of ``tasks`` (those ``fetched`` already: {future: results}) per pass and
        brick; a failure names the brick and pass."""
        out = {}
        # a failed task first: the others' results are not waited for
        for fut, js in sorted(tasks.items(), key=lambda item: item[0].status in ("pending", "finished")):
            try:
                out.update(zip(js, fetched[fut] if fut in fetched else fut.result()))
            except Exception as e:                  # noqa: BLE001 (the reason is reported)
                for f in tasks:
                    f.cancel()
                p, k = js[e.index] if isinstance(e, TaskError) else js[0]
                raise task_failure(f"{self.names[k]}, {what} {p}", e, self.plan.diagnose()) from e
        return [[out[(p, k)] for k in range(len(self.texts))] for p in range(count)]

    def close(self):
        """Drop the bricks from the workers (and close a cluster started here)."""
        if self.client is not None:
            with contextlib.suppress(Exception):
                self.client.run(release, self.prefix)
            self._stack.close()
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def checkerboard(grid_index, workers):
    """The bricks (their (i, j, k) in ``grid_index``) in the order that deals them out to
    ``workers`` one at a time as a checkerboard: the n-th brick of each class (i + j + k) mod
    ``workers`` in turn, so that neighbours go to different workers.

    >>> checkerboard([(i, j, k) for k in (0, 1) for j in (0, 1) for i in (0, 1)], 2)
    [0, 1, 3, 2, 5, 4, 6, 7]
    """
    classes = [[b for b, idx in enumerate(grid_index) if sum(idx) % workers == c] for c in range(workers)]
    return [c[n] for n in range(max(map(len, classes))) for c in classes if n < len(c)]


def composite_pieces(pieces, background, grid_index, counts):
    """Sort-last 'over' of the bricks' :class:`dvr_mi.distributed.resident.Piece` s of one pass, then the
    background piece's radiance (the whole frame): (H, W, 3). In one visibility order for every
    ray where the camera is a point (:func:`dvr_mi.distributed.resident.visibility_order`), each brick's
    rectangle alone; else per pixel by entry distance
    (:func:`dvr_mi.distributed.cluster.composite`).

    Worked numbers: as :func:`dvr_mi.distributed.cluster.composite`, two bricks along a ray with
    L = 0.5, T = 0.5 (nearer) and L = 0.2, T = 0.8, background 1: 1.0."""
    bg = background.pixels[..., :3]
    H, W = bg.shape[:2]
    order = visibility_order(grid_index, [p.side for p in pieces], counts)
    if order is None:
        full = []
        for p in pieces:
            img = np.zeros((H, W, 5), np.float32)
            img[..., 3], img[..., 4] = 1.0, np.inf
            if p.pixels is not None:
                r, c = p.offset
                img[r:r + p.pixels.shape[0], c:c + p.pixels.shape[1]] = p.pixels
            full.append(img)
        return composite(full, bg) if full else bg.astype(np.float32)
    L = np.zeros((H, W, 3), np.float64)
    T = np.ones((H, W), np.float64)
    for b in order:
        p = pieces[b]
        if p.pixels is None:
            continue
        (r, c), (h, w) = p.offset, p.pixels.shape[:2]
        Tw, Lw = T[r:r + h, c:c + w], L[r:r + h, c:c + w]
        Lw += Tw[..., None] * p.pixels[..., :3]
        Tw *= p.pixels[..., 3]
    L += T[..., None] * bg
    return L.astype(np.float32)


def splittable(scene_path, defines=None):
    """Whether the scene has a ``tfmedium`` volume file to split into bricks; where it has none
    (a medium defined in the scene) a :class:`BrickingWarning` says that it renders whole."""
    if ScenePlan(scene_path, defines).has_volume_file():
        return True
    warnings.warn(f"{scene_path}: no tfmedium volume file to split into bricks (a medium defined "
                  "in the scene); rendered whole, as one task", BrickingWarning, stacklevel=3)
    return False


def render_bricked(scene_path, bricks, cluster=None, **options):
    """One frame of a scene rendered brick-parallel on ``cluster`` (:class:`BrickedRenderer`, its
    bricks dropped after; ``options``: ``spp``, ``seed``, ``variant``, ``defines``): the (H, W, 3)
    image. A scene without a ``tfmedium`` volume file is rendered whole, as one task (with a
    :class:`BrickingWarning`)."""
    checked = options_of(RenderOptions, "render_bricked", options)
    worker_mitsuba(checked.variant, 0)
    if not splittable(scene_path, checked.defines):
        return render_frames(scene_path, [({}, None)], cluster, **options)[0][..., :3]
    with BrickedRenderer(scene_path, bricks, cluster, **options) as r:
        return r.render()
