"""Beyond one process, on Dask: what the coordinator and the workers share (the scene file read
for distribution, the tasks' Mitsuba set-up, the cluster, failures reported by name, the
per-pixel sort-last composite) and batches of whole frames (a turntable orbit, a sweep of an XML
default) as tasks. Sort-last rendering of one volume in bricks is :mod:`dvr_mi.distributed.bricked` (its
bricks resident on the workers: :mod:`dvr_mi.distributed.resident`).

Frames. ``render_frames`` renders whole frames as tasks (each a complete render of the scene,
with a camera or an XML default changed).

The engine is Dask's distributed scheduler: without a scheduler address a ``LocalCluster`` of
worker processes is started and closed; a worker that dies has its tasks run again elsewhere
(Dask's own retry), a task that fails for a reason fails the render, naming the brick or frame.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import os
import xml.etree.ElementTree as ET

import numpy as np

from ..render.camera import CameraMove
from ..core.errors import error_line, innermost
from ..core.params import options_of
from ..core.interrupts import forkserver_without_ctrl_c
import gc
from ..space.skipping import max_sigma_over_ranges


class DistributedRenderError(RuntimeError):
    """A brick or frame failed (the message names it and the reason)."""


# -- the scene file -------------------------------------------------------------------------------
def substitute(text, params):
    """``text`` with every ``$name`` replaced by ``params[name]``, as Mitsuba's parser fills XML
    defaults (a longer name before a shorter one it starts with).

    >>> substitute("marschner-lobb:$n", {"n": "64"})
    'marschner-lobb:64'
    >>> substitute("$ab $a", {"a": "1", "ab": "7"})
    '7 1'
    """
    if "$" not in text:
        return text
    for key in sorted(params, key=len, reverse=True):
        text = text.replace("$" + key, str(params[key]))
    return text


class ScenePlan:
    """A scene XML read for distribution, resolved as ``mi.load_file(path, **defines)`` would:
    ``$name`` references filled from the defines and the file's ``<default>``s (a define the file
    never references is refused, as Mitsuba refuses it), and relative file names searched for
    the way Mitsuba's file resolver does for a loaded file: in the scene's folder, then in the
    working directory (``search_path``, handed to the workers: :func:`load_scene_text`)."""

    def __init__(self, path, defines=None):
        self.given = str(path)
        self.path = os.path.abspath(path)
        self.folder = os.path.dirname(self.path)
        self.search_path = [self.folder, os.getcwd()]
        self.defines = {k: str(v) for k, v in (defines or {}).items()}
        try:
            self.tree = ET.parse(self.path)
        except (OSError, ET.ParseError) as e:
            raise DistributedRenderError(f"{e}") from None
        self.root = self.tree.getroot()
        self.defaults = {d.get("name"): d.get("value", "") for d in self.root.iter("default")}
        referenced = ET.tostring(self.root, encoding="unicode")
        unused = [k for k in self.defines if "$" + k not in referenced]
        if unused:
            raise DistributedRenderError("Found unused parameters: " +
                                         " ".join(f"- ${k}={self.defines[k]}" for k in unused))

    def params(self, extra=None):
        """The ``$name`` values: the file's defaults, overridden by the defines, then ``extra``."""
        extra = {k: str(v) for k, v in (extra or {}).items()}
        unknown = [k for k in extra if k not in self.defaults]
        if unknown:
            raise DistributedRenderError(f"the scene has no <default name=\"{unknown[0]}\"> to set "
                                         f"(its defaults: {', '.join(self.defaults) or 'none'})")
        return {**self.defaults, **self.defines, **extra}

    def resolve(self, name):
        """A file name as the workers' file resolver finds it (``search_path`` first)."""
        if os.path.isabs(name) or name.startswith("marschner-lobb:"):
            return name
        return next((os.path.join(p, name) for p in self.search_path if os.path.exists(os.path.join(p, name))),
                    name)

    def integrator(self):
        nodes = [n for n in self.root.iter("integrator")]
        if len(nodes) != 1 or substitute(nodes[0].get("type", ""), self.params()) != "dvr":
            raise DistributedRenderError("bricked rendering needs one integrator of type 'dvr'")
        return nodes[0]

    def _volume_media(self):
        """The scene's tfmedium elements that read a volume file (what bricks split)."""
        return [m for m in self.root.iter("medium") if m.get("type") == "tfmedium"
                and any(c.get("name") == "filename" for c in m)]

    def volume_medium(self):
        media = self._volume_media()
        if len(media) != 1 or len(list(self.root.iter("medium"))) != 1:
            raise DistributedRenderError(
                f"bricked rendering needs exactly one medium, a tfmedium with "
                f"a 'filename' (found {len(list(self.root.iter('medium')))} media)")
        return media[0]

    def has_volume_file(self):
        """The scene has a tfmedium that reads a volume file."""
        return bool(self._volume_media())

    def volume_file(self):
        return self.resolve(self.medium_value("filename"))

    def medium_value(self, name):
        """The volume medium's parameter ``name`` ($defaults filled), or None."""
        node = next((c for c in self.volume_medium() if c.get("name") == name), None)
        return None if node is None else substitute(node.get("value", ""), self.params())

    def check_film(self):
        for rf in self.root.iter("rfilter"):
            if rf.get("type") != "box":
                raise DistributedRenderError(
                    f"bricked rendering needs the film's box filter (a pixel is "
                    f"then one ray per sample, composited exactly), got rfilter '{rf.get('type')}'")

    def sample_count(self):
        for node in self.root.iter("integer"):
            if node.get("name") == "sample_count":
                return int(substitute(node.get("value"), self.params()))
        return 1

    def text(self, integrator=None, medium=None, samples=None, extra=None):
        """The scene as self-contained XML text (every ``$name`` filled, no ``<default>``), with
        parameters set: ``integrator``/``medium``: {name: (tag, value)} on the dvr integrator and
        the tfmedium; ``samples``: the sampler's count; ``extra``: more XML defaults to set."""
        params = self.params(extra)
        root = copy.deepcopy(self.root)
        for d in [d for d in root if d.tag == "default"]:
            root.remove(d)
        for node in root.iter():
            for k, v in node.attrib.items():
                node.set(k, substitute(v, params))
        if integrator:
            _set_params(next(root.iter("integrator")), integrator)
        if medium:
            med = next(m for m in root.iter("medium") if m.get("type") == "tfmedium")
            _set_params(med, medium)
        if samples is not None:
            for sampler in root.iter("sampler"):
                _set_params(sampler, {"sample_count": ("integer", str(samples))})
        return ET.tostring(root, encoding="unicode")

    def diagnose(self, extra=None):
        """The error ``mi.load_file`` gives for this scene (with ``extra`` defaults), or None: a
        worker's load error is reported as the single render reports it (file, line, plugin)."""
        import mitsuba as mi
        try:
            self.params(extra)                   # an unknown default is refused first
            scene = mi.load_file(self.given, **self.defines, **{k: str(v) for k, v in (extra or {}).items()})
        except Exception as e:               # noqa: BLE001 (the error is the result)
            e.__context__ = None                 # its own error, whatever was being handled here
            return e
        _release(scene)
        return None


def _set_params(node, params):
    for name, (tag, value) in params.items():
        for child in [c for c in node if c.get("name") == name]:
            node.remove(child)
        ET.SubElement(node, tag, {"name": name, "value": value})


# -- tasks (run in the workers) --------------------------------------------------------------------
def worker_mitsuba(variant, threads):
    """Mitsuba in a task's process: ``variant`` set, the plugins registered, and Dr.Jit's threads
    set to ``threads`` (0: left as they are); returns the ``mitsuba`` module."""
    import drjit as dr
    import mitsuba as mi
    if mi.variant() != variant:
        mi.set_variant(variant)
    import dvr_mi.render.plugins  # noqa: F401
    if threads:
        dr.set_thread_count(threads)
    return mi


def load_scene_text(xml_text, search_path):
    """``mi.load_string(xml_text)`` with relative file names found as for the scene file
    (``ScenePlan.search_path``: its folder first), the thread's file resolver restored after."""
    import mitsuba as mi
    resolver = mi.file_resolver()
    saved = mi.FileResolver(resolver)
    for folder in reversed(search_path):
        resolver.prepend(folder)
    try:
        return mi.load_string(xml_text)
    finally:
        mi.set_file_resolver(saved)


def _release(scene):
    """Free a task's device memory now (Dr.Jit keeps freed blocks for reuse: a worker that
    renders brick after brick would hold the largest ones)."""
    import drjit as dr
    del scene
    gc.collect()
    dr.flush_malloc_cache()


def is_empty_brick(scene):
    """The scene's brick holds no data value with a non-zero extinction."""
    medium = next((s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None), None)
    if medium is None or getattr(medium, "owned_box", lambda: None)() is None:
        return False
    lo, hi = medium.data_range()                    # reduced on the device: no host copy
    bound = max_sigma_over_ranges(medium.compiled, np.array([lo]), np.array([hi]), medium.scale_value)
    return float(np.max(bound)) == 0.0


@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """What every task of a distributed render renders with: ``spp`` samples per pixel (0: the
    scene's), the ``seed``, the Mitsuba ``variant`` the workers load, and ``defines``, the scene
    file's ``<default>`` values to set (names to strings)."""
    spp: int = 0
    seed: int = 0
    variant: str = "llvm_ad_rgb"
    defines: dict = None


@contextlib.contextmanager
def cluster_client(cluster=None):
    """A Dask client of ``cluster``: a ``distributed.Client`` (used as it is), a scheduler's
    address (a string), or a number of worker processes of a LocalCluster started here and
    closed after (None: the core count; :func:`dask_client`)."""
    if cluster is not None and not isinstance(cluster, (int, str)):
        yield cluster
        return
    scheduler = cluster if isinstance(cluster, str) else None
    with dask_client(workers=None if scheduler else cluster, scheduler=scheduler) as client:
        yield client


def render_frame(xml_text, search_path, options: RenderOptions, angle=None, threads=0, move=None):
    """A whole frame (H, W, C) of the scene text; ``move``: a :class:`dvr_mi.render.camera.CameraMove`
    of its camera, ``angle``: then a turntable turn by that many radians."""
    mi = worker_mitsuba(options.variant, threads)
    scene = load_scene_text(xml_text, search_path)
    (move or CameraMove()).apply(scene, angle or 0.0)
    img = np.array(mi.render(scene, seed=options.seed, spp=options.spp), np.float32)
    _release(scene)
    return img


# -- the coordinator -------------------------------------------------------------------------------
@contextlib.contextmanager
def dask_client(workers=None, scheduler=None, memory_limit="auto"):
    """A Dask client: of the cluster at ``scheduler``, or of a LocalCluster of ``workers`` worker
    processes (default: the core count) started here and closed after."""
    import dask
    from distributed import Client, LocalCluster
    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # renders hold no spillable data: a worker over its memory_limit is restarted (and its tasks
    # run again), never paused with its task half done
    memory = {"distributed.worker.memory.target": False, "distributed.worker.memory.spill": False,
              "distributed.worker.memory.pause": False}
    # a failed task is reported by the coordinator, in one line: no worker log on the terminal
    # dashboard_address ":0": a free port (the scheduler serves HTTP even without a dashboard, and
    # on a busy default port it says so)
    # the workers forked from a server that ignores Ctrl-C: the command handles it (it closes the
    # cluster, or kills it), no worker prints a traceback of its own
    forking = {"distributed.worker.multiprocessing-method": "forkserver"}
    with dask.config.set({**memory, **forking}):
        forkserver_without_ctrl_c()
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                          memory_limit=memory_limit, silence_logs=logging.CRITICAL) as cluster, \
                Client(cluster) as client:
            yield client


def threads_per_task(client):
    """Dr.Jit threads per task: the cores of a machine shared by the workers on it (a local
    cluster: all workers are on this machine)."""
    info = client.scheduler_info()["workers"]
    per_host = {}
    for w in info.values():
        per_host[w["host"]] = per_host.get(w["host"], 0) + 1
    cores = os.cpu_count() or 1
    return max(1, cores // max(per_host.values())) if per_host else 0


#: Times a brick's task may lose its worker in one frame (it is then run again elsewhere).
MAX_LOST_WORKERS = 3

#: What a task that lost its worker too often probably needs.
MEMORY_HINT = ("a worker over its memory_limit is restarted, and its task with it; give the workers more memory, "
               "or use more bricks and more workers")


def gather_named(client, futures, names, diagnose=None):
    """The results of ``futures``. A failure raises :class:`DistributedRenderError` with one
    line: the scene's own load error where loading it here fails the same way (``diagnose(i)``:
    that error or None), else the brick or frame, and the reason. The worker's exception is the
    error's ``__cause__`` (``dvr-mi --verbose`` prints its traceback)."""
    out = []
    for i, (fut, name) in enumerate(zip(futures, names)):
        try:
            out.append(fut.result())
        except Exception as e:                      # noqa: BLE001 (the reason is reported)
            for f in futures:
                f.cancel()
            raise task_failure(name, e, diagnose(i) if diagnose is not None else None) from e
    return out


def task_failure(name, e, local=None):
    """The :class:`DistributedRenderError` of task ``name`` that raised ``e``: the scene's own load
    error ``local`` where loading it here fails the same way, else the task's name and reason
    (``e`` a :class:`TaskError`: the reason its worker gave)."""
    if local is not None:
        return DistributedRenderError(error_line(local))
    kind, text = (e.kind, e.text) if isinstance(e, TaskError) else (type(innermost(e)).__name__, error_line(e))
    hint = f" ({MEMORY_HINT})" if kind == "KilledWorker" else ""
    return DistributedRenderError(f"{name} failed: {kind}: {text}{hint}")


class TaskError(Exception):
    """What failed in a task that runs several (its ``index``-th), the exception's ``kind`` and
    its one line ``text``: the args only, which is what survives the trip back to the client."""

    def __init__(self, index, kind, text):
        super().__init__(index, kind, text)
        self.index, self.kind, self.text = index, kind, text

    def __str__(self):
        return f"{self.kind}: {self.text}"


def run_each(task, calls):
    """A worker's task that runs ``task(*args)`` for each args of ``calls`` in turn (the bricks one
    worker holds, in one task a frame): their results; the first failure a :class:`TaskError`."""
    out = []
    for i, args in enumerate(calls):
        try:
            out.append(task(*args))
        except Exception as e:                      # noqa: BLE001 (reported by index)
            raise TaskError(i, type(innermost(e)).__name__, error_line(e)) from e
    return out


def composite(pieces, background):
    """Sort-last 'over' of brick renders (each (H, W, 5): L, T, t_entry) in visibility order,
    then the background (H, W, >= 3): (H, W, 3). Per pixel, the pieces sorted by entry distance:

        L = sum_b (prod_{b' in front of b} T_b') L_b + (prod_b T_b) I0,

    the 'over' compositing rule applied to pieces of rays instead of samples.

    Worked numbers: two bricks along a ray, the nearer (t_entry 1) with L = 0.5, T = 0.5, the
    farther (t_entry 2) with L = 0.2, T = 0.8, background 1: 0.5 + 0.5 0.2 + 0.5 0.8 1 = 1.0."""
    stack = np.stack(pieces)                                  # (B, H, W, 5)
    order = np.argsort(stack[..., 4], axis=0, kind="stable")
    stack = np.take_along_axis(stack, order[..., None], axis=0)
    L = np.zeros(stack.shape[1:3] + (3,), np.float64)
    T = np.ones(stack.shape[1:3], np.float64)
    for piece in stack:
        L += T[..., None] * piece[..., :3]
        T *= piece[..., 3]
    return (L + T[..., None] * np.asarray(background, np.float64)[..., :3]).astype(np.float32)


def render_frames(scene_path, frames, cluster=None, move=None, progress=None, **options):
    """Frames as Dask tasks on ``cluster`` (:func:`cluster_client`): ``frames`` a list of (XML
    defaults to set, orbit angle or None), each camera moved by ``move`` (a
    :class:`dvr_mi.render.camera.CameraMove`) before its turn; ``options``: ``spp``, ``seed``,
    ``variant``, ``defines`` (:class:`RenderOptions`). Returns the images in order
    (``progress(done, total, "frames")`` as they finish)."""
    options = options_of(RenderOptions, "render_frames", options)
    worker_mitsuba(options.variant, 0)
    plan = ScenePlan(scene_path, options.defines)
    texts = [plan.text(extra=d) for d, _ in frames]
    with cluster_client(cluster) as c:
        threads = threads_per_task(c)
        futures = [c.submit(render_frame, t, plan.search_path, options, angle, threads, move, pure=False)
                   for t, (_, angle) in zip(texts, frames)]
        if progress is not None:
            from distributed import as_completed
            for done, _ in enumerate(as_completed(futures), 1):
                progress(done, len(futures), "frames")
        names = [f"frame {i}" + (f" ({', '.join(f'{k}={v}' for k, v in d.items())})" if d else "")
                 for i, (d, _) in enumerate(frames)]
        return gather_named(c, futures, names, lambda i: plan.diagnose(frames[i][0]))
