"""Progress of long work on a terminal: one line on stderr, redrawn in place.

:class:`Progress` draws ``dvr-mi: render [#########-----------] 9/20 tiles 3.1 s`` while work
advances and clears the line when it ends. It draws only where stderr is a terminal and it is
not asked to be quiet, so that logs, pipes and tests see only the command's own lines. Whoever
does the work reports to it through a callback, ``progress(done, total, unit)``: the renderer's
parts (:meth:`dvr_mi.render.integrator.DVRIntegrator.render_parts`), frames of an orbit or a sweep,
bricks of a bricked pass, studies of the validator.
"""
from __future__ import annotations

import sys
import time

#: Width of the bar, in characters.
WIDTH = 24

#: Least seconds between two redraws.
REDRAW = 0.1

#: Seconds of work before the line first shows (shorter work shows none).
DELAY = 1.0


def bar(done, total, width=WIDTH):
    """The bar's characters.

    >>> bar(3, 8, 8)
    '###-----'
    """
    filled = 0 if total <= 0 else min(width, int(width * done / total))
    return "#" * filled + "-" * (width - filled)


class Progress:
    """A progress line for ``what`` (a word: ``render``, ``orbit``, ...) on ``stream`` (stderr),
    drawn only where ``enabled`` (default: the stream is a terminal) and once the work has
    taken ``delay`` seconds. Call it as ``progress(done, total, unit)``; :meth:`close` clears the
    line. A context manager."""

    def __init__(self, what, enabled=None, stream=None, delay=DELAY):
        self.what, self.stream, self.delay = what, stream or sys.stderr, delay
        self.enabled = self.stream.isatty() if enabled is None else bool(enabled)
        self.start = time.perf_counter()
        self._last, self._shown, self._state = 0.0, False, None

    def __call__(self, done, total, unit=""):
        self._state = (done, total, unit)
        if not self.enabled:
            return
        now = time.perf_counter()
        if (not self._shown and now - self.start < self.delay) or (done < total and now - self._last < REDRAW):
            return
        self._draw(now)

    def _draw(self, now):
        done, total, unit = self._state
        self._last = now
        line = f"dvr-mi: {self.what} [{bar(done, total)}] {done}/{total} {unit} {now - self.start:.1f} s"
        self.stream.write("\r\033[K" + line)
        self.stream.flush()
        self._shown = True

    def above(self, stream, text):
        """Write ``text`` (whole lines) to ``stream`` above the progress line: the line is
        cleared first and drawn again after, so that the two do not mix on one terminal."""
        shown = self._shown
        self.close()
        stream.write(text)
        stream.flush()
        if shown:
            self._draw(time.perf_counter())

    def close(self):
        if self._shown:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self._shown = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def quiet(done, total, unit=""):
    """A progress callback that shows nothing."""
