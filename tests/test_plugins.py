"""Registration per variant; unsupported variants get a clear error, not a crash."""
import os
import subprocess
import sys

import pytest
import mitsuba as mi

from conftest import constant_grid, error_text

ROOT = os.path.join(os.path.dirname(__file__), "..")


@pytest.mark.parametrize("variant", ["llvm_ad_rgb", "llvm_ad_mono", "llvm_ad_spectral"])
def test_plugins_registered_after_set_variant(variant):
    mi.set_variant(variant)
    integ = mi.load_dict({"type": "dvr"})
    med = mi.load_dict({"type": "tfmedium", "data": constant_grid(0.5), "transfer_function": "0 1 1 1 1"})
    assert type(integ).__name__ == "DVRIntegrator" and isinstance(integ, mi.CppADIntegrator)
    assert "RBIntegrator" in [c.__name__ for c in type(integ).__mro__]
    assert isinstance(med, mi.Medium) and type(med).__name__ == "TFMedium"


def test_switching_back_and_forth_keeps_classes_per_variant():
    for variant in ("llvm_ad_mono", "llvm_ad_spectral", "llvm_ad_rgb", "llvm_ad_mono"):
        mi.set_variant(variant)
        med = mi.load_dict({"type": "tfmedium", "data": constant_grid(0.5), "transfer_function": "0 1 1 1 1"})
        assert isinstance(med, mi.Medium)


def test_scalar_variant_gets_a_clear_error():
    mi.set_variant("scalar_rgb")
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "dvr"})
    text = error_text(e.value)
    assert "dvr: the Mitsuba variant 'scalar_rgb' is not supported; dvr_mi needs a JIT variant: llvm_ad_rgb" in text


def test_import_before_any_variant_then_set_variant():
    code = ("import dvr_mi, mitsuba as mi; mi.set_variant('llvm_ad_mono'); "
            "print(type(mi.load_dict({'type': 'dvr'})).__name__)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "DVRIntegrator"
