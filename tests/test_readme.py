"""The README is a guide whose examples run: every code block is executed as written (Python
blocks in a fresh interpreter, from the checkout's root and from another folder; the shell
blocks one after another in one bash, as a user types them into a new terminal whose PATH holds
none of the project's commands, from the root and, with the checkout's files named by their
full paths, from another folder), the XML block inside a scene; a block is left out only where a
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


def run(args, cwd=ROOT, env=None, **kw):
    r = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    return r


@pytest.mark.parametrize("body, why", blocks("python"))
def test_python_blocks_run_from_any_folder(body, why, tmp_path):
    assert why is None, "every Python block runs"
    run([sys.executable, "-c", body])
    run([sys.executable, "-c", body], cwd=tmp_path)


@pytest.mark.parametrize("body, why", blocks("python", os.path.join(ROOT, "docs", "distributed.md"))
                         + blocks("python", os.path.join(ROOT, "docs", "speed.md")))
def test_the_guides_python_runs(body, why, tmp_path):
    """The distributed and speed guides' examples, as a user saves one to a file and runs it from
    the checkout (Dask's workers start anew)."""
    script = tmp_path / "example.py"
    script.write_text(body)
    run([sys.executable, str(script)])


def new_terminal():
    """The environment of a user's new shell: this one's PATH without any folder that holds a
    command of the project (``dvr-mi``), no virtualenv active."""
    folders = [p for p in os.environ.get("PATH", "").split(os.pathsep)
               if p and not os.path.exists(os.path.join(p, "dvr-mi"))]
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(folders)
    return env


def shell_script(anywhere=False):
    """The README's shell blocks (not skipped) as one script; ``anywhere``: the checkout's files
    (its scenes, its virtualenv, its Makefile) named by their full paths, to run from elsewhere."""
    body = "\n".join(b for b, why in (p.values for p in blocks("sh")) if why is None)
    if anywhere:
        body = re.sub(r"(?<![\w/.])scenes/", ROOT + "/scenes/", body)
        body = body.replace("source .venv/", f"source {ROOT}/.venv/").replace("make demo", f"make -C {ROOT} demo")
    return body


@pytest.fixture(scope="module")
def checkout_venv():
    if not os.path.isfile(os.path.join(ROOT, ".venv", "bin", "activate")):
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("no .venv in the checkout under CI (make test creates it)")
        pytest.skip("the checkout has no .venv (make demo creates it): the README's commands need it")


def test_the_new_terminal_has_none_of_our_commands():
    r = subprocess.run(["bash", "-c", "command -v dvr-mi || echo none"], env=new_terminal(), capture_output=True,
                       text=True)
    assert r.stdout.strip() == "none", r.stdout


@pytest.mark.parametrize("where", ["root", "another folder"])
def test_shell_blocks_run_as_written_in_a_new_terminal(checkout_venv, where, tmp_path):
    """As a user follows the README after ``make demo``: every shell block, in order, in one
    bash with nothing of ours on PATH; from the checkout, and from another folder."""
    script = shell_script(anywhere=where != "root")
    cwd = ROOT if where == "root" else tmp_path
    run(["bash", "-e", "-o", "pipefail", "-c", script], cwd=cwd, env=new_terminal())
    singles = [out for line in script.splitlines() if "--orbit" not in line and "--sweep" not in line
               for out in re.findall(r"-o (\S+\.(?:png|exr))", line)]
    assert singles and all(os.path.getsize(os.path.join(cwd, out)) > 0 for out in singles), singles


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


def test_no_two_examples_write_the_same_file():
    """Each command of the guide writes pictures of its own: running them in order leaves every one."""
    outs = re.findall(r"(?:-o|--save-scene) (\S+)", shell_script())
    assert outs and len(outs) == len(set(outs)), outs


def test_only_setup_blocks_are_skipped():
    skipped = [why for _, why in (p.values for p in blocks("sh")) if why is not None]
    # system install; the test suite itself; the viewer, which serves until Ctrl-C (tests/test_viewer.py
    # runs it as a command, in a real browser)
    assert len(skipped) == 3 and any("tests/test_viewer.py" in why for why in skipped), skipped


def test_parameter_tables_are_the_docstrings():
    from dvr_mi.render.plugin_docs import plugin_tables, refreshed
    text = open(README).read()
    assert "<!-- parameters: dvr -->" in text and "<!-- parameters: tfmedium -->" in text
    assert refreshed(text, plugin_tables()) == text, "run: python -m dvr_mi.render.plugin_docs README.md"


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
