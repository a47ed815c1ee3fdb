"""What ``pip install`` puts into an environment: the project's own import name only."""
import os
import subprocess
import sys
import zipfile

ROOT = os.path.join(os.path.dirname(__file__), "..")


def test_the_wheel_installs_only_dvr_mi(tmp_path):
    """The validator (validation/ in the repository) installs as dvr_mi.validation: no top-level
    module named ``validation`` (or anything else) lands in site-packages."""
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                        "-w", str(tmp_path), ROOT], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wheel = next(p for p in os.listdir(tmp_path) if p.endswith(".whl"))
    names = zipfile.ZipFile(tmp_path / wheel).namelist()
    top = {n.split("/", 1)[0] for n in names}
    assert {t for t in top if not t.endswith(".dist-info")} == {"dvr_mi"}
    assert "dvr_mi/validation/runner.py" in names and "dvr_mi/validation/studies/placement.py" in names
    assert "dvr_mi/classification/presets/ct-bone.json" in names and "dvr_mi/classification/presets/mr-default.json" in names   # the presets ship
    assert "dvr_mi/scenes/ct_head.xml" in names and "dvr_mi/scenes/tf/ct_bone_skin.json" in names  # and the scenes


def test_the_validator_imports_under_the_project_name():
    import dvr_mi.validation.runner as runner
    assert os.path.samefile(os.path.dirname(runner.__file__), os.path.join(ROOT, "validation"))


def test_every_validator_module_imports_before_a_variant_is_set():
    """``dvr-mi validate`` imports the studies before it picks a variant: no module may touch a
    variant-specific Mitsuba type at import time."""
    r = subprocess.run([sys.executable, "-c", "import dvr_mi.validation.runner, dvr_mi.cli"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
