""":class:`FrameLoop`: the viewer's render thread, progressive to a certified frame.

Input (a camera move, a transfer-function edit, a setting) only bumps a version number; the
thread renders the newest state when it is free, so frames never queue behind the mouse. While
the user drags, each frame renders at the largest size of :data:`SCALES` (times the still size)
whose measured time fits the render budget (half the period of the target rate, as VTK's
interactive update rate chooses a cost per frame; the other half is the wait for the frame in
progress, the encoding and the transfer); when input stops, the still frames follow, each only
if nothing new came: the full size at 1 sample per pixel, then the still samples, with the
rule itself where it is ``split``: the frame of the chosen tolerance ("certified" with shading
emission, where ``split``'s bound holds, "estimated" with phong). Interactive frames of a ``split`` view use ``riemann``; its cost is
measured per size, and a size that has not yet rendered is not chosen while dragging, except
the smallest.
"""
from __future__ import annotations

import gc
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..classification.transfer_function import linear_to_srgb

#: Interactive sizes, as fractions of the still frame's edge (largest first).
SCALES = (1.0, 0.75, 0.5, 0.375, 0.25, 0.125)

#: Seconds after the last input before the still frames start (a drag's events come closer).
SETTLE = 0.12

#: Seconds a button may be held still before the still frames start anyway (a release the page
#: never sent, as one outside the window, must not leave the view unfinished).
HELD_STILL = 1.0

#: A still frame expected to take longer than this (seconds) renders in parts of about
#: :data:`PART_SECONDS` each (at most :data:`MAX_PARTS`): the page shows how many are done, and
#: new input ends the frame at the next part instead of waiting for its end.
LONG_FRAME, PART_SECONDS, MAX_PARTS = 1.0, 0.25, 32


class Superseded(Exception):
    """A still frame in parts given up for newer input."""


@dataclass(frozen=True)
class Frame:
    """A rendered frame: the image (uint8 sRGB, rows x cols x 3), what it is (``stage``:
    interactive, full, samples, certified or estimated), its size, rule, samples, the
    tolerance where the rule is split, the input version it shows, and its render time."""
    image: np.ndarray
    stage: str
    size: int
    quadrature: str
    shading: str
    spp: int
    tolerance: float | None
    version: int
    seconds: float
    input_time: float = 0.0         # time.time() of the newest input the frame shows
    final: bool = False             # the last still frame of its input

    def status(self) -> str:
        """The page's status line.

        >>> img = np.zeros((2, 2, 3), np.uint8)
        >>> Frame(img, "certified", 512, "split", "emission", 4, 1e-3, 3, 0.4).status()
        '512x512, split, 4 spp: certified, every pixel within 1e-03 of the exact integral (0.40 s)'
        """
        what = f"{self.size}x{self.size}, {self.quadrature}, {self.spp} spp"
        if self.stage == "certified":
            return f"{what}: certified, every pixel within {self.tolerance:.0e} of the exact integral ({self.seconds:.2f} s)"
        if self.stage == "estimated":
            return (f"{what}: estimated within {self.tolerance:.0e} (shading {self.shading}: the bound holds for "
                    f"emission only) ({self.seconds:.2f} s)")
        label = {"interactive": "interactive", "full": "full size", "samples": "still"}[self.stage]
        return f"{what}: {label} ({self.seconds * 1e3:.0f} ms)"


#: 8-bit sRGB of 4096 linear values from 0 to 1 (:func:`srgb8`'s table).
SRGB_TABLE = np.round(255 * linear_to_srgb(np.linspace(0, 1, 4096))).astype(np.uint8)


def srgb8(img):
    """Linear RGB (float, any shape ... x 3) as 8-bit sRGB, through a 4096-entry table.

    >>> srgb8(np.array([[0.0, 0.5, 1.0]])).tolist()
    [[0, 188, 255]]
    """
    idx = np.clip(np.nan_to_num(img, nan=0.0) * 4095 + 0.5, 0, 4095).astype(np.int32)
    return np.ascontiguousarray(SRGB_TABLE[idx])


class FrameLoop:
    """Render ``view``'s frames on a thread of its own; each frame goes to ``on_frame(frame)``
    (from that thread); an error to ``on_error(message)``, and the loop goes on. ``fps``: the
    target rate while dragging."""

    def __init__(self, view, on_frame, on_error=None, fps=20.0, on_start=None):
        self.view, self.on_frame, self.on_error = view, on_frame, on_error or (lambda m: None)
        # a still frame begins or goes on: what it is, and the fraction done (None: not known)
        self.on_start = on_start or (lambda text, fraction=None: None)
        self.fps = float(fps)
        self.version = 0
        self.last_input = 0.0
        self.input_time = 0.0                # time.time() of the newest input (what a frame shows)
        self.dragging = False
        self.cost = {}                       # (size, rule, shading) -> measured seconds (the last)
        self._cv = threading.Condition()
        self._stop = False
        self._shown = (0, "idle")            # (version, still step, "interactive", "failed" or "idle")
        self._thread = threading.Thread(target=self._run, name="dvr-mi viewer frames", daemon=True)
        self.still = None                    # the last still frame (what Save image writes)
        self.still_image = None              # its float image

    def start(self):
        """Start the thread. Python's automatic garbage collection is off while it runs, and the
        thread collects between frames instead: a collection on another thread that frees Dr.Jit
        arrays while this one is inside a frozen frame (which calls back into Python holding
        Dr.Jit's lock) deadlocks the two."""
        self._gc_was_enabled = gc.isenabled()
        gc.disable()
        self._thread.start()
        return self

    def stop(self):
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(5.0)
        if getattr(self, "_gc_was_enabled", False):
            gc.enable()

    def changed(self, dragging=None, settled=False):
        """New input: render the newest state next (``dragging``: a button is held;
        ``settled``: the input ends an interaction, as a button's release, so that the still
        frames start at once)."""
        with self._cv:
            self.version += 1
            self.input_time = time.time()
            self.last_input = 0.0 if settled else time.monotonic()
            if dragging is not None:
                self.dragging = dragging
            self._cv.notify_all()

    # -- the thread ---------------------------------------------------------------------------------
    def stages(self, s):
        """The still frames of settings ``s``, in order: (stage, spp, rule).

        ``split``'s certified frame comes first at 1 sample per pixel (the bound is per ray:
        certified as soon as each pixel's one ray is), then at the still samples."""
        stages = [("full", 1, s.quadrature if s.quadrature != "split" else "riemann")]
        if s.quadrature == "split":
            name = "certified" if s.shading == "emission" else "estimated"
            stages += [(name, spp, "split") for spp in sorted({1, s.spp})]
        else:
            stages.append(("samples", s.spp, s.quadrature))
        return stages

    def _plan(self):
        """The next frame for the current version: (stage, size, spp, rule, step, final), or
        None (``step``: the index of a still stage; ``final``: the last of them)."""
        s = self.view.settings
        version, step = self._shown
        if version == self.version and step in ("failed", "idle"):
            return None                      # an error shown, or nothing asked yet: wait for input
        quiet = time.monotonic() - self.last_input
        held = self.dragging and quiet < HELD_STILL
        if held and version == self.version:
            return None                      # a button held still: the drag goes on
        interacting = held or quiet < SETTLE
        if version != self.version and interacting:
            rule = "riemann" if s.quadrature == "split" else s.quadrature
            return "interactive", self._interactive_size(s), 1, rule, "interactive", False
        stages = self.stages(s)
        nxt = step + 1 if version == self.version and isinstance(step, int) else 0
        if nxt >= len(stages):
            return None
        name, spp, rule = stages[nxt]
        return name, s.size, spp, rule, nxt, nxt == len(stages) - 1

    def _interactive_size(self, s):
        """The largest of the interactive sizes whose time fits the budget: measured, or where a
        size has not rendered yet, predicted from the nearest smaller one that has, as if the
        time grew with the pixels (it grows less: a fixed part does not), so that the loop
        tries a larger size only when it should fit."""
        budget = 0.5 / self.fps
        sizes = [max(16, int(round(s.size * f / 8)) * 8) for f in SCALES]
        rule = "riemann" if s.quadrature == "split" else s.quadrature
        measured = {size: t for (size, r, shading), t in self.cost.items() if r == rule and shading == s.shading}
        for size in sizes:
            t = measured.get(size)
            smaller = [m for m in measured if m < size]
            if t is None and smaller:
                ref = max(smaller)
                t = measured[ref] * (size / ref) ** 2
            if t is not None and t <= budget:
                return size
        return sizes[-1]

    def starting(self, stage, size, spp, rule, shading):
        """What the page says while a still frame renders, with its expected time where a frame
        of that size and rule has rendered before (at 1 spp: times ``spp``).

        >>> loop = FrameLoop(None, print)
        >>> loop.cost[(512, "split", "emission")] = 0.3
        >>> loop.starting("certified", 512, 4, "split", "emission")
        'rendering 512x512, split, 4 spp (certified), about 1.2 s'
        """
        text = f"rendering {size}x{size}, {rule}, {spp} spp ({stage})"
        t = self.cost.get((size, rule, shading))
        return text if t is None else f"{text}, about {t * spp:.1f} s"

    def parts(self, size, spp, rule, shading):
        """The parts of a still frame (None: one launch): where a frame of that size and rule has
        rendered before and this one, at ``spp``, is expected to take over :data:`LONG_FRAME`.

        >>> loop = FrameLoop(None, print)
        >>> loop.cost[(2048, "split", "emission")] = 0.5
        >>> loop.parts(2048, 4, "split", "emission"), loop.parts(2048, 1, "split", "emission")
        (8, None)
        """
        t = self.cost.get((size, rule, shading))
        if t is None or t * spp <= LONG_FRAME:
            return None
        return min(MAX_PARTS, max(2, int(np.ceil(t * spp / PART_SECONDS))))

    def _progress(self, version, text):
        """The callback of a frame in parts: the page shows ``text`` and the parts done; newer
        input (or the loop's end) gives the frame up (:class:`Superseded`)."""
        def progress(done, total, _unit):
            if self.version != version or self._stop:
                raise Superseded
            self.on_start(f"{text}: {done} of {total} parts", done / total)
        return progress

    def _run(self):
        while True:
            with self._cv:
                while not self._stop:
                    plan = self._plan()
                    if plan is not None:
                        break
                    remaining = (HELD_STILL if self.dragging else SETTLE) - (time.monotonic() - self.last_input)
                    if remaining <= 0:
                        gc.collect()                   # idle: a full collection, here (see start)
                    self._cv.wait(remaining + 0.005 if remaining > 0 else None)
                if self._stop:
                    return
                version, input_time = self.version, self.input_time
            stage, size, spp, rule, step, final = plan
            s = self.view.settings
            parts = progress = None
            if stage != "interactive":
                text = self.starting(stage, size, spp, rule, s.shading)
                parts = self.parts(size, spp, rule, s.shading)
                progress = self._progress(version, text) if parts else None
                self.on_start(text, 0.0 if parts else None)
            try:
                t = time.perf_counter()
                img = self.view.render(size, spp, 0, quadrature=rule, parts=parts, progress=progress)
                seconds = time.perf_counter() - t
            except Superseded:
                continue                                   # the newer input's frames come next
            except Exception as e:                         # noqa: BLE001 (shown in the page; the loop goes on)
                self._shown = (version, "failed")
                self.on_error(str(e).splitlines()[-1] if str(e) else type(e).__name__)
                continue
            if spp == 1:
                self.cost[(size, rule, s.shading)] = seconds
            frame = Frame(srgb8(img), stage, size, rule, s.shading, spp,
                          s.tolerance if rule == "split" else None, version, seconds, input_time, final)
            gc.collect(0)                              # the young objects of this frame (see start)
            self._shown = (version, step)
            if stage != "interactive":
                self.still, self.still_image = frame, img
            self.on_frame(frame)
