"""The command line on a terminal, as a user sees it (``dvr-mi`` in a pseudo-terminal): a
progress line for long work, none when piped or with --quiet; Ctrl-C (the terminal's ^C, which
reaches every process of the command) stops within a second with one line and exit status 130,
leaves no file, and no process of a local cluster behind."""
import os
import pty
import select
import signal
import sys
import time

import subprocess

import psutil
import pytest

from conftest import CT_HEAD, scene_path
from dvr_mi.core.interrupts import INTERRUPTED, LINE
from dvr_mi.core.progress import Progress, bar

DVR_MI = [sys.executable, "-m", "dvr_mi.cli", "render"]

#: How long after ^C the command may take to end: the one second the user is promised, and a
#: half for a loaded test machine's process exit.
STOP_WITHIN = 1.5


def on_terminal(args, cwd, interrupt_after=None, timeout=300):
    """Run ``args`` with a pseudo-terminal as its terminal: (everything it wrote, exit status,
    seconds from ^C to its end or None, the pids of its processes when ^C was typed)."""
    pid, fd = pty.fork()
    if pid == 0:                                   # the child: the command, its terminal the pty
        os.chdir(cwd)
        # Ctrl-C as a shell leaves it for a command in the foreground (a test run started in
        # the background of a script has SIGINT ignored, and ignoring is inherited)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.execv(args[0], args)
    out, start, sent, family = b"", time.monotonic(), None, []
    try:
        while True:
            now = time.monotonic()
            if interrupt_after is not None and sent is None and now - start > interrupt_after:
                family = [pid] + [c.pid for c in psutil.Process(pid).children(recursive=True)]
                os.write(fd, b"\x03")              # ^C: the terminal signals the whole foreground group
                sent = time.monotonic()
            if now - start > timeout:
                os.kill(pid, signal.SIGKILL)
                raise AssertionError(f"no end within {timeout} s: {out.decode(errors='replace')}")
            ready, _, _ = select.select([fd], [], [], 0.02)
            if ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:                    # the command ended: its terminal is closed
                    break
                if not data:
                    break
                out += data
    finally:
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    end = time.monotonic()
    return out.decode(errors="replace"), os.waitstatus_to_exitcode(status), (end - sent) if sent else None, family


def test_the_bar_and_its_line():
    class Tty:
        text = ""

        def isatty(self):
            return True

        def write(self, s):
            Tty.text += s

        def flush(self):
            pass
    assert bar(3, 8, 8) == "###-----" and bar(9, 8, 8) == "########" and bar(0, 0, 4) == "----"
    with Progress("render", stream=Tty(), delay=0.0) as p:
        p(2, 4, "tiles")
    assert "dvr-mi: render [############------------] 2/4 tiles" in Tty.text and Tty.text.endswith("\r\033[K")
    Tty.text = ""
    with Progress("render", stream=Tty(), enabled=False, delay=0.0) as p:
        p(2, 4, "tiles")
    assert Tty.text == ""


LONG = [scene_path("ct_head.xml"), "-D", "res=256", "-D", "spp=64", "-D", "shading=phong"]


@pytest.mark.needs_data(CT_HEAD)
def test_a_long_render_shows_its_tiles_on_a_terminal_and_nothing_when_quiet_or_piped(tmp_path):
    out = tmp_path / "ct.png"
    text, status, _, _ = on_terminal(DVR_MI + LONG + ["-o", str(out)], tmp_path)
    assert status == 0, text
    assert "dvr-mi: render [" in text and "/8 tiles" in text, text       # 256^2 x 64 spp: 8 parts of 2^19
    assert text.count("\r\033[K") >= 2 and "wrote" in text.split("\r\033[K")[-1]  # the line cleared
    text, status, _, _ = on_terminal(DVR_MI + LONG + ["-o", str(out), "--quiet"], tmp_path)
    assert status == 0 and "tiles" not in text and "\033[K" not in text, text
    piped = subprocess.run(DVR_MI + LONG + ["-o", str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert piped.returncode == 0 and "tiles" not in piped.stderr + piped.stdout, piped.stderr


def visible_lines(text):
    """The lines a terminal shows at the end (each redrawn line its last state, ^C's echo aside)."""
    shown = text.replace("^C", "").replace("\r\033[K", "\n").replace("\033[K", "")
    return [ln.strip() for ln in shown.replace("\r", "\n").splitlines() if ln.strip()]


def leftovers(folder):
    return sorted(os.listdir(folder))


def test_ctrl_c_stops_a_render_within_a_second(tmp_path):
    """Typed in the middle of a long render (spp 1024: tens of seconds): one line, status 130, no
    traceback, no image and no temporary file in the output folder."""
    text, status, took, _ = on_terminal(DVR_MI + [scene_path("demo.xml"), "-o", str(tmp_path / "demo.png"),
                                                  "-D", "res=256", "-D", "spp=1024"], tmp_path, interrupt_after=4.0)
    assert status == INTERRUPTED, text
    assert took < STOP_WITHIN, took
    assert visible_lines(text)[-1] == LINE and "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert leftovers(tmp_path) == [], leftovers(tmp_path)


def test_ctrl_c_stops_an_orbit_and_its_local_cluster(tmp_path):
    """An orbit on a local cluster it started: within a second, one line, and none of its
    processes (scheduler, nannies, workers) left running."""
    text, status, took, family = on_terminal(
        DVR_MI + [scene_path("demo.xml"), "-o", str(tmp_path / "turn.png"), "--orbit", "24", "--workers", "2",
                  "-D", "res=128", "-D", "spp=256"], tmp_path, interrupt_after=8.0)
    assert status == INTERRUPTED, text
    assert took < STOP_WITHIN, took
    assert visible_lines(text)[-1] == LINE, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert len(family) >= 3, family                  # the command and its cluster's processes were running
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"
                                              for p in family):
        time.sleep(0.1)
    alive = [p for p in family if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]
    assert not alive, [psutil.Process(p).cmdline() for p in alive]
    assert not [f for f in leftovers(tmp_path) if f.startswith("tmp")], leftovers(tmp_path)


def test_an_orbit_and_bricks_count_frames_and_bricks_on_a_terminal(tmp_path):
    """Work on a cluster reports what it waits for: an orbit its frames, a bricked frame its
    bricks' tasks; the line is cleared before the command's own lines."""
    text, status, _, _ = on_terminal(DVR_MI + [scene_path("demo.xml"), "-o", str(tmp_path / "turn.png"), "--orbit", "3",
                                               "--workers", "1", "-D", "res=32", "-D", "spp=1"], tmp_path)
    assert status == 0, text
    assert "dvr-mi: orbit [" in text and "3/3 frames" in text, text
    assert "wrote" in text.split("\r\033[K")[-1]
    text, status, _, _ = on_terminal(DVR_MI + [scene_path("demo.xml"), "-o", str(tmp_path / "b.png"), "--bricks", "4",
                                               "--workers", "1", "-D", "res=64", "-D", "spp=32"], tmp_path)
    assert status == 0, text
    assert "dvr-mi: bricks [" in text and " bricks " in text.split("dvr-mi: bricks [")[-1], text


BENCH = """
import sys, time
from dvr_mi.core.interrupts import interruptible
from dvr_mi.core.progress import Progress
from dvr_mi.validation.bench.__main__ import run

def main():
    benchmarks = [
        ("table", [sys.executable, "-c", "import time; print('table one'); time.sleep(1.5); print('its row')"]),
        ("broken", [sys.executable, "-c", "import sys; print('no data', file=sys.stderr); sys.exit(3)"]),
        ("long", [sys.executable, "-c", "import sys, time; time.sleep(float(sys.argv[1]))", sys.argv[1]]),
    ]
    with Progress("bench", delay=0.0) as progress:
        failed = run(benchmarks, progress)
    print("failed:", *failed)
sys.exit(interruptible(main))
"""


def test_make_bench_counts_its_benchmarks_and_stops_on_ctrl_c(tmp_path):
    """``make bench``'s driver (``python -m dvr_mi.validation.bench``) on a terminal: each
    benchmark's lines pass through above the progress line (never on one line with it), a
    failure is reported and the rest run; Ctrl-C in a silent benchmark ends it all within a
    second, the benchmark's process killed."""
    script = tmp_path / "bench.py"
    script.write_text(BENCH)
    text, status, _, _ = on_terminal([sys.executable, str(script), "0.1"], tmp_path)
    lines = visible_lines(text)
    assert status == 0, text
    assert {"table one", "its row", "no data", "dvr-mi bench: broken failed (exit status 3)", "failed: broken"} <= set(lines), lines
    assert "dvr-mi: bench [" in text and "0/3 benchmarks (table)" in text, text
    assert not [ln for ln in lines if "dvr-mi: bench [" in ln and ("table one" in ln or "its row" in ln)], lines
    text, status, took, family = on_terminal([sys.executable, str(script), "60"], tmp_path, interrupt_after=5.0)
    assert status == INTERRUPTED and took < STOP_WITHIN, (status, took, text)
    assert visible_lines(text)[-1] == LINE and "Traceback" not in text, text
    assert len(family) >= 2, family
    time.sleep(0.5)
    assert not [p for p in family if psutil.pid_exists(p) and psutil.Process(p).status() != "zombie"]


def test_the_bench_driver_names_what_it_runs():
    from dvr_mi.validation.bench.__main__ import BENCHMARKS, commands
    names = [name for name, _ in commands("out")]
    assert names == [b[0] for b in BENCHMARKS] and "compare_vtk" in names and "cli" in names
    assert all(any(a.startswith("out/") or a == "out" for a in argv) for _, argv in commands("out"))
    with pytest.raises(SystemExit, match="unknown benchmark nope; choose from throughput, rules"):
        commands("out", ["rules", "nope"])
