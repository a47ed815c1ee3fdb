"""The shape of the code: sizes a reader can take in, modules without import circles, studies
that stand alone, a render context that stays as prepared."""
import ast
import pathlib

import pytest

from conftest import perspective

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "dvr_mi"
STUDIES = ROOT / "validation" / "studies"

#: Largest class and function in dvr_mi/, in lines of code (docstrings, comments and blank lines
#: aside).
MAX_CLASS_LINES = 250
MAX_FUNCTION_LINES = 60


def code_lines(node, lines):
    """Lines of ``node`` that are code: not blank, not comments, not docstrings (its own or of
    what it defines)."""
    docs = set()
    for n in ast.walk(node):
        body = getattr(n, "body", None)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and body:
            first = body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                docs.update(range(first.lineno, first.end_lineno + 1))
    return sum(1 for ln in range(node.lineno, node.end_lineno + 1)
               if ln not in docs and lines[ln - 1].strip() and not lines[ln - 1].strip().startswith("#"))


def definitions():
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                yield path.relative_to(ROOT), node, code_lines(node, text.splitlines())


def test_code_lines_counts_code_only():
    text = 'def f():\n    """Doc\n    more."""\n    # a comment\n\n    return 1\n'
    assert code_lines(ast.parse(text).body[0], text.splitlines()) == 2


def test_classes_and_functions_fit_on_a_screen_or_few():
    too_long = [f"{path}: {type(node).__name__} {node.name} has {n} lines of code"
                for path, node, n in definitions()
                if n > (MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES)]
    assert not too_long, "\n".join(too_long)


def module_imports(path, package):
    """The modules of ``package`` that ``path`` imports at module level (not inside functions)."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                names = [node.module] if node.module else [a.name for a in node.names]
                out.update(n.split(".")[0] for n in names)
            elif node.module and node.module.startswith(package + "."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith(package + "."))
    return out


def test_no_import_circles_in_the_package():
    modules = {p.stem: p for p in PACKAGE.glob("*.py")}
    graph = {m: module_imports(p, "dvr_mi") & set(modules) for m, p in modules.items()}
    state, circles = {}, []

    def visit(m, trail):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                circles.append(" -> ".join(trail[trail.index(n):] + [n]))
            elif n not in state:
                visit(n, trail + [n])
        state[m] = "done"
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not circles, circles


def test_no_study_imports_another():
    studies = {p.stem for p in STUDIES.glob("*.py")} - {"__init__"}
    for path in STUDIES.glob("*.py"):
        tree = ast.parse(path.read_text())
        imported = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1:
                    imported.update([node.module] if node.module else [a.name for a in node.names])
                elif node.module and ".studies" in node.module:
                    imported.update(a.name for a in node.names)
        assert not (imported & studies) - {path.stem}, f"{path.name} imports {imported & studies}"


def test_the_render_context_is_read_only():
    import mitsuba as mi
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr"}, "sensor": perspective((0, 0, 4), 4),
                          "env": {"type": "constant"}})
    ctx = scene.integrator().prepare_context(scene, scene.sensors()[0])
    with pytest.raises(AttributeError, match="prepared once and read-only.*'dx'"):
        ctx.dx = 1.0
    assert ctx.with_rule(ctx.rule.pilot or ctx.rule).dx is ctx.dx
