"""Find a libLLVM that Dr.Jit's LLVM backend can use safely, before drjit is imported.

Dr.Jit 1.5 loads libLLVM at import time. With LLVM 15 or 16 the first ``dr.maximum`` in a kernel
aborts the whole process (``LLVM ERROR: Cannot select ... fmaximum``), which no Python code can
catch. This module therefore runs before ``import drjit``:

* if ``DRJIT_LIBLLVM_PATH`` is unset, it looks for ``libLLVM`` >= 17 in the usual places and sets the
  variable to the newest one it finds;
* if only LLVM < 17 is installed (or ``DRJIT_LIBLLVM_PATH`` names one), or drjit was already
  imported with such an LLVM, it raises :class:`ImportError` saying what to install.

No LLVM at all is not an error here: Dr.Jit then disables its LLVM backend and reports that
itself when an ``llvm_*`` variant is requested, while ``cuda_*`` variants keep working.
"""
from __future__ import annotations

import glob
import os
import re
import subprocess
import sys

#: Oldest LLVM major version whose code generation Dr.Jit 1.5 survives (19 is the verified one).
MIN_LLVM_MAJOR = 17

FIX_HINT = (
    "Install LLVM 19 and point Dr.Jit at it: `apt-get install -y libllvm19` (Debian/Ubuntu), then "
    "`export DRJIT_LIBLLVM_PATH=$(dpkg -L libllvm19 | grep 'libLLVM-19.so$')` before starting Python "
    "(import dvr_mi before drjit/mitsuba and it sets the variable itself)."
)

_SEARCH_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
)

_VERSION_RE = re.compile(r"(?:libLLVM[-.]?|llvm-)(\d+)")


def llvm_major_from_path(path: str) -> int | None:
    """Major version of a libLLVM file from its name or the name it links to.

    >>> llvm_major_from_path('/usr/lib/x86_64-linux-gnu/libLLVM-19.so')
    19
    >>> llvm_major_from_path('/usr/lib/llvm-15/lib/libLLVM.so.1')
    15
    """
    for name in (path, os.path.realpath(path)):
        versions = [int(v) for v in _VERSION_RE.findall(name)]
        if versions:
            return max(versions)
        m = re.search(r"libLLVM\.so\.(\d+)", name)
        if m:
            return int(m.group(1))
    return None


def find_libllvm() -> list[tuple[int, str]]:
    """All libLLVM files found on this machine, as (major, path), newest first."""
    found: dict[str, tuple[int, str]] = {}
    candidates = [p for g in _SEARCH_GLOBS for p in glob.glob(g)] + _ldconfig_candidates()
    for path in candidates:
        if not os.path.isfile(path):
            continue
        major = llvm_major_from_path(path)
        if major is not None:
            found.setdefault(os.path.realpath(path), (major, path))
    return sorted(found.values(), reverse=True)


def _ldconfig_candidates() -> list[str]:
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.split("=>")[-1].strip() for line in out.splitlines() if "libLLVM" in line]


def configure() -> None:
    """Make sure drjit will load (or has loaded) an LLVM >= MIN_LLVM_MAJOR; raise ImportError if not."""
    if "drjit" in sys.modules:
        check_loaded()
        return
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        major = llvm_major_from_path(env)
        if not os.path.isfile(env):
            raise ImportError(f"dvr_mi: DRJIT_LIBLLVM_PATH={env!r} does not exist. {FIX_HINT}")
        if major is not None and major < MIN_LLVM_MAJOR:
            raise ImportError(
                f"dvr_mi: DRJIT_LIBLLVM_PATH={env!r} is LLVM {major}; Dr.Jit 1.5 aborts the process "
                f"with LLVM < {MIN_LLVM_MAJOR} (`Cannot select ... fmaximum`). {FIX_HINT}")
        return
    libs = find_libllvm()
    good = [path for major, path in libs if major >= MIN_LLVM_MAJOR]
    if good:
        os.environ["DRJIT_LIBLLVM_PATH"] = good[0]
    elif libs:
        versions = ", ".join(f"LLVM {m} ({p})" for m, p in libs)
        raise ImportError(
            f"dvr_mi: only {versions} found; Dr.Jit 1.5 aborts the process with LLVM < "
            f"{MIN_LLVM_MAJOR} (`Cannot select ... fmaximum`). {FIX_HINT}")


def check_loaded() -> None:
    """Raise ImportError if the drjit in this process loaded an LLVM < MIN_LLVM_MAJOR."""
    import drjit as dr
    try:
        version = dr.detail.llvm_version()
    except Exception:  # LLVM backend unavailable: nothing that could abort
        return
    if version and version[0] and version[0] < MIN_LLVM_MAJOR:
        raise ImportError(
            f"dvr_mi: drjit was imported before dvr_mi and loaded LLVM {'.'.join(map(str, version))}; "
            f"Dr.Jit 1.5 aborts the process with LLVM < {MIN_LLVM_MAJOR}. Import dvr_mi first, or "
            f"set DRJIT_LIBLLVM_PATH. {FIX_HINT}")
