"""Ctrl-C for the command line: stop within a second, say so in one line, leave nothing behind.

Python turns Ctrl-C into ``KeyboardInterrupt`` only when the main thread next runs Python code;
a render kernel, a compilation or a wait in C++ can hold it for many seconds. :class:`Interrupts`
watches for the signal from a second thread (``signal.set_wakeup_fd``: the interpreter writes a
byte the moment the signal arrives, whatever the main thread is doing) and gives the main thread
``grace`` seconds to unwind (its ``finally`` blocks remove temporary files and close the Dask
cluster it started). A main thread still busy after that is not waited for: the watcher removes
the temporary files registered with :meth:`Interrupts.temporary`, kills the processes this one
started (a local cluster's workers) and ends the process; a main thread that did unwind ends it
the same way, without waiting for the interpreter's own exit. Either way the user sees one line,
``dvr-mi: interrupted``, and the exit status is 130 (128 + SIGINT), as a shell reports it.
"""
from __future__ import annotations

import contextlib
import logging
import os
import select
import signal
import sys
import threading

#: Exit status of an interrupted command.
INTERRUPTED = 130

#: What the command prints when interrupted.
LINE = "dvr-mi: interrupted"


class Interrupts:
    """Watch for Ctrl-C while the block runs (module docstring); ``grace``: seconds the main
    thread has to unwind before the process ends without it."""

    def __init__(self, grace=0.6, stream=None):
        self.grace, self.stream = grace, stream
        self.files = set()
        self._lock = threading.Lock()
        self._said = False
        self._done = threading.Event()
        self.received = False                   # Ctrl-C came (any error after it is its doing)

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self                        # signals reach the main thread only
        self._read, write = os.pipe()
        os.set_blocking(write, False)
        self._write = write
        self._previous = signal.set_wakeup_fd(write, warn_on_full_buffer=False)
        self._watcher = threading.Thread(target=self._watch, name="dvr-mi interrupts", daemon=True)
        self._watcher.start()
        return self

    def __exit__(self, kind, exc, tb):
        self._done.set()
        if hasattr(self, "_read"):
            signal.set_wakeup_fd(self._previous)
            os.write(self._write, b"\0")       # wake the watcher to end
            self._watcher.join(1.0)
            os.close(self._read)
            os.close(self._write)
        return False

    def rearm(self):
        """Take the signal back from an event loop that took it (``asyncio``'s signal handlers
        replace the wakeup descriptor): from the main thread, once the loop runs. Ctrl-C then
        ends the process as everywhere else, whatever the loop is doing."""
        if hasattr(self, "_write") and threading.current_thread() is threading.main_thread():
            signal.set_wakeup_fd(self._write, warn_on_full_buffer=False)
            signal.signal(signal.SIGINT, signal.default_int_handler)

    @contextlib.contextmanager
    def temporary(self, path):
        """Within the block, ``path`` is removed should the process end on Ctrl-C."""
        self.files.add(path)
        try:
            yield path
        finally:
            self.files.discard(path)

    def say(self):
        """Print the one line (once, whoever calls first)."""
        with self._lock:
            if self._said:
                return
            self._said = True
        stream = self.stream or sys.stderr
        with contextlib.suppress(Exception):
            stream.write("\r\033[K" if stream.isatty() else "")
            stream.write(LINE + "\n")
            stream.flush()

    def _watch(self):
        with contextlib.suppress(ImportError):
            import psutil  # noqa: F401  (now, not after Ctrl-C: kill_children must be quick)
        while not self._done.is_set():
            ready, _, _ = select.select([self._read], [], [])
            data = os.read(self._read, 64) if ready else b""
            if self._done.is_set():
                return
            if bytes([signal.SIGINT]) in data:
                self.received = True
                # what the libraries log while the process unwinds (a Dask cluster's closed
                # connections, with their tracebacks) would follow the one line
                logging.disable(logging.CRITICAL)
                if not self._done.wait(self.grace):
                    self.end()

    def end(self):
        """End the process on Ctrl-C, now: the line, the temporary files removed, the processes
        this one started killed, and no wait for the interpreter's own exit (a Dask cluster's
        shutdown after Ctrl-C waits 10 s for its threads). The watcher calls it where the main
        thread did not unwind in time; the main thread where it did."""
        self.say()
        for path in list(self.files):
            with contextlib.suppress(OSError):
                os.remove(path)
        kill_children()
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os._exit(INTERRUPTED)


def interruptible(fn, *args, interrupts=None):
    """``fn(*args)`` as a command runs: within ``interrupts`` (a new :class:`Interrupts` by
    default), Ctrl-C, or any error it made a library raise, ends the process with the one line
    and status 130; other errors pass."""
    interrupts = interrupts or Interrupts()
    with interrupts:
        try:
            return fn(*args)
        except (KeyboardInterrupt, Exception) as e:   # Ctrl-C, or what it made a library raise
            if not (caused_by_interrupt(e) or interrupts.received):
                raise
            interrupts.end()                           # exits: no wait for the interpreter's own exit


def caused_by_interrupt(exc) -> bool:
    """Whether ``exc`` is Ctrl-C in disguise: a KeyboardInterrupt raised in Python code that C++
    called (a plugin's method while Dr.Jit traces) reaches the caller wrapped in a RuntimeError."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, KeyboardInterrupt) or "KeyboardInterrupt" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def kill_children():
    """Kill every process this one started (and theirs): a local Dask cluster's nannies and
    workers. Python's multiprocessing resource tracker is left to end by itself when this
    process does (killed first, it is reported as having died and is started again)."""
    try:
        import psutil
    except ImportError:                         # distributed depends on psutil; without it, nothing started
        return
    with contextlib.suppress(Exception):
        children = [c for c in psutil.Process().children(recursive=True)
                    if "resource_tracker" not in " ".join(_cmdline(c))]
        for child in children:
            with contextlib.suppress(Exception):
                child.kill()
        psutil.wait_procs(children, timeout=1.0)


def _cmdline(process):
    try:
        return process.cmdline()
    except Exception:                           # noqa: BLE001 (gone, or not ours to read)
        return []


def forkserver_without_ctrl_c():
    """Start Python's multiprocessing fork server (where a local Dask cluster with the
    ``forkserver`` method forks its workers) with Ctrl-C ignored, so that every worker forked from
    it ignores Ctrl-C from its first instruction: the terminal sends Ctrl-C to every process of
    the command, and the workers, instead of printing their own tracebacks, are closed or killed
    by the command. The fork server keeps SIGINT ignored in the processes it forks (Python does
    not install its Ctrl-C handler where the signal is ignored at start). SIGINT is ignored here
    only while the server starts (a fraction of a second); from the main thread only."""
    import multiprocessing.forkserver as forkserver
    from distributed.utils import get_mp_context
    get_mp_context()                           # Dask's list of modules the server imports first
    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)
