"""The README is a guide whose examples run: every code block is executed as written, from the
checkout's root (Python blocks in a fresh interpreter, shell blocks in bash with the virtualenv's
commands first on PATH), the XML block inside a scene; a block is left out only where a
``<!-- readme-test: skip (reason) -->`` line says why. The parameter tables are the plugins'
docstrings, the guide stays under 300 lines and speaks of the project only."""
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import mitsuba as mi

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
README = os.path.join(ROOT, "README.md")
FENCE = re.compile(r"(?:<!-- readme-test: skip \((?P<why>[^)]+)\) -->\n)?```(?P<lang>\w+)\n(?P<body>.*?)```", re.S)


def blocks(lang, page=README):
    text = open(page).read()
    found = [(m["body"], m["why"]) for m in FENCE.finditer(text) if m["lang"] == lang]
    return [pytest.param(body, why, id=f"{lang}-{i}") for i, (body, why) in enumerate(found)]


def run(args, **kw):
    env = dict(os.environ, PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    r = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    return r


@pytest.mark.parametrize("body, why", blocks("python"))
def test_python_blocks_run(body, why):
    assert why is None, "every Python block runs"
    run([sys.executable, "-c", body])


@pytest.mark.parametrize("body, why", blocks("python", os.path.join(ROOT, "docs", "distributed.md"))
                         + blocks("python", os.path.join(ROOT, "docs", "speed.md")))
def test_the_guides_python_runs(body, why, tmp_path):
    """The distributed and speed guides' examples, as a user saves one to a file and runs it from
    the checkout (Dask's workers start anew)."""
    script = tmp_path / "example.py"
    script.write_text(body)
    run([sys.executable, str(script)])


@pytest.mark.parametrize("body, why", blocks("sh"))
def test_shell_blocks_run(body, why):
    if why is not None:
        pytest.skip(why)
    run(["bash", "-e", "-o", "pipefail", "-c", body])


def test_the_xml_block_renders_in_a_scene(tmp_path):
    (body, _), = [p.values for p in blocks("xml")]
    os.symlink(os.path.join(ROOT, "scenes", "tf"), tmp_path / "tf")
    scene = (tmp_path / "scene.xml")
    scene.write_text('<scene version="3.0.0">' + body +
                     '<sensor type="perspective"><transform name="to_world"><lookat origin="250, 560, 250" '
                     'target="0, 0, 0" up="0, 0, 1"/></transform><film type="hdrfilm"><integer name="width" '
                     'value="16"/><integer name="height" value="16"/></film></sensor>'
                     '<emitter type="directional"><vector name="direction" value="-0.4, -1, -0.6"/></emitter></scene>')
    img = np.array(mi.render(mi.load_file(str(scene))))
    assert np.isfinite(img).all() and img.max() > 0.05         # the head is there


def test_only_setup_blocks_are_skipped():
    skipped = [why for _, why in (p.values for p in blocks("sh")) if why is not None]
    assert len(skipped) == 2, skipped                          # system install; the test suite itself


def test_parameter_tables_are_the_docstrings():
    from dvr_mi.plugin_docs import plugin_tables, refreshed
    text = open(README).read()
    assert "<!-- parameters: dvr -->" in text and "<!-- parameters: tfmedium -->" in text
    assert refreshed(text, plugin_tables()) == text, "run: python -m dvr_mi.plugin_docs README.md"


def test_the_guide_is_short_and_speaks_of_the_project_only():
    text = open(README).read()
    assert len(text.splitlines()) <= 300
    for page in ["README.md"] + [os.path.join("docs", f) for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md")]:
        words = open(os.path.join(ROOT, page)).read().lower()
        for word in (r"\bsession", r"\bissue\b", r"previous readme"):     # "tissue" is no issue
            assert not re.search(word, words), (page, word)
    for page in ["README.md"] + [os.path.join("docs", f) for f in os.listdir(os.path.join(ROOT, "docs")) if f.endswith(".md")]:
        folder = os.path.dirname(os.path.join(ROOT, page))
        for link in re.findall(r"\]\(([^)#]+)\)", open(os.path.join(ROOT, page)).read()):   # links and pictures exist
            assert os.path.exists(os.path.join(folder, link)), (page, link)
