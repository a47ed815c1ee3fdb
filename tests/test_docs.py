"""The words in the code: every ``>>>`` example of dvr_mi and the validator runs and gives what
it shows, and every cross-reference of a docstring (``:func:``, ``:class:``, ``:meth:``,
``:mod:``, ``:data:``, ``:attr:``, ``:exc:``) names something that exists."""
import ast
import builtins
import doctest
import importlib
import importlib.util
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
ROLE = re.compile(r":(func|class|meth|mod|data|attr|exc):`~?([^`<>]+)`")


def modules():
    """(dotted name, path) of every module of dvr_mi and of the validator (dvr_mi.validation)."""
    out = []
    for folder, prefix in ((ROOT / "dvr_mi", []), (ROOT / "validation", ["dvr_mi"])):
        for path in sorted(folder.rglob("*.py")):
            parts = prefix + list(path.relative_to(ROOT).with_suffix("").parts)
            out.append((".".join(parts[:-1] if parts[-1] == "__init__" else parts), path))
    return out


MODULES = modules()


@pytest.mark.parametrize("name", [n for n, p in MODULES if ">>>" in p.read_text()])
def test_the_examples_run(name):
    module = importlib.import_module(name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    failures = []
    for test in doctest.DocTestFinder().find(module):
        result = runner.run(test, out=failures.append)
        assert result.failed == 0, "".join(failures)


def resolves(ref, module):
    """Whether ``ref`` names an object: dotted from ``dvr_mi``, relative to the module's package
    (``.name``), a name of the module (or an attribute of one), a member of one of its classes,
    or a builtin."""
    ref = re.sub(r"\s+", "", ref)
    if ref.startswith("."):
        ref = importlib.util.resolve_name(ref, module.__package__)
    if ref.startswith("dvr_mi"):
        parts = ref.split(".")
        for k in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:k]))
            except ImportError:
                continue
            return _has(obj, parts[k:])
        return False
    head, *rest = ref.split(".")
    ns = vars(module)
    if head in ns:
        return _has(ns[head], rest)
    if hasattr(builtins, head):
        return _has(getattr(builtins, head), rest)
    return any(isinstance(v, type) and v.__module__ == module.__name__ and _has(v, [head, *rest])
               for v in ns.values())


def _has(obj, attrs):
    for a in attrs:
        if not hasattr(obj, a):
            return False
        obj = getattr(obj, a)
    return True


def test_cross_references_name_what_exists():
    wrong = []
    for name, path in MODULES:
        module = importlib.import_module(name)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                for role, ref in ROLE.findall(ast.get_docstring(node, clean=False) or ""):
                    if not resolves(ref, module):
                        wrong.append(f"{path.relative_to(ROOT)}: :{role}:`{ref}`")
    assert not wrong, "\n".join(wrong)


def test_a_wrong_reference_is_found():
    import dvr_mi.render.camera as camera
    assert resolves("view_frame", camera) and resolves("dvr_mi.render.frozen.FrozenRenderer.render", camera)
    assert resolves(".frozen.FrozenRenderer", camera) and resolves("ValueError", camera)
    assert not resolves("dvr_mi.render.camera.no_such_function", camera) and not resolves("no_such_name", camera)
