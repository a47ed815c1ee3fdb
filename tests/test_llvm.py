"""libLLVM detection: bad versions give an ImportError with the fix, never the process abort."""
import os
import subprocess
import sys

import pytest

from dvr_mi import _llvm

ROOT = os.path.join(os.path.dirname(__file__), "..")
LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so"


def test_version_from_path():
    assert _llvm.llvm_major_from_path("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert _llvm.llvm_major_from_path("/usr/lib/llvm-15/lib/libLLVM.so.1") == 15
    assert _llvm.llvm_major_from_path("/usr/lib/libLLVM.so.18.1") == 18


def test_loaded_llvm_is_good():
    import drjit as dr
    assert dr.detail.llvm_version()[0] >= _llvm.MIN_LLVM_MAJOR


def run(code, env_extra):
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)


def test_unset_path_is_filled_with_a_good_llvm():
    r = run("import os, dvr_mi, drjit as dr; print(os.environ['DRJIT_LIBLLVM_PATH'], dr.detail.llvm_version()[0])", {})
    assert r.returncode == 0, r.stderr
    path, major = r.stdout.split()
    assert int(major) >= 17 and _llvm.llvm_major_from_path(path) == int(major)


@pytest.mark.skipif(not os.path.exists(LLVM15), reason="libLLVM 15 not installed")
def test_env_pointing_at_llvm15_is_refused():
    r = run("import dvr_mi", {"DRJIT_LIBLLVM_PATH": LLVM15})
    assert r.returncode == 1 and "Traceback" in r.stderr
    assert "is LLVM 15; Dr.Jit 1.5 aborts the process" in r.stderr and "apt-get install -y libllvm19" in r.stderr


@pytest.mark.skipif(not os.path.exists(LLVM15), reason="libLLVM 15 not installed")
def test_drjit_imported_first_with_llvm15_is_refused():
    r = run("import drjit, mitsuba; import dvr_mi", {"DRJIT_LIBLLVM_PATH": LLVM15})
    assert r.returncode == 1
    assert "drjit was imported before dvr_mi and loaded LLVM 15" in r.stderr


def test_missing_path_is_refused():
    r = run("import dvr_mi", {"DRJIT_LIBLLVM_PATH": "/nonexistent/libLLVM-19.so"})
    assert r.returncode == 1 and "does not exist" in r.stderr


def test_only_old_llvm_found_is_refused(tmp_path, monkeypatch):
    fake = tmp_path / "libLLVM-16.so"
    fake.write_bytes(b"")
    monkeypatch.setattr(_llvm, "_SEARCH_GLOBS", (str(tmp_path / "libLLVM*.so*"),))
    monkeypatch.setattr(_llvm, "_ldconfig_candidates", lambda: [])
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.delitem(sys.modules, "drjit")      # configure() checks before drjit loads
    with pytest.raises(ImportError, match=r"only LLVM 16 .* found; Dr.Jit 1.5 aborts"):
        _llvm.configure()
    assert "DRJIT_LIBLLVM_PATH" not in os.environ
