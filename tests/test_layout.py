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
        if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and body:
            first = body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                docs.update(range(first.lineno, first.end_lineno + 1))
    first, last = getattr(node, "lineno", 1), getattr(node, "end_lineno", len(lines))   # a module: all of it
    return sum(1 for ln in range(first, last + 1)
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
    module = '"""A module\n\nits docstring."""\nX = 1\n' + text          # a whole module: its docstring too
    assert code_lines(ast.parse(module), module.splitlines()) == 3


def test_classes_and_functions_fit_on_a_screen_or_few():
    too_long = [f"{path}: {type(node).__name__} {node.name} has {n} lines of code"
                for path, node, n in definitions()
                if n > (MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES)]
    assert not too_long, "\n".join(too_long)


#: Largest module in dvr_mi/, in lines of code.
MAX_MODULE_LINES = 400


def test_no_module_is_over_400_lines_of_code():
    too_long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        n = code_lines(ast.parse(text), text.splitlines())
        if n > MAX_MODULE_LINES:
            too_long.append(f"{path.relative_to(ROOT)}: {n} lines of code")
    assert not too_long, "\n".join(too_long)


def package_modules():
    """Every module of dvr_mi (dotted name -> path)."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports_of(name, path, modules):
    """(module imported, name imported or None, line) for every import of dvr_mi in ``path`` (the
    module ``name``), at module level and inside functions; ``from P import M`` of a module M
    counts as importing M."""
    is_package = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == "dvr_mi":
                for alias in node.names:
                    full = f"{target}.{alias.name}"
                    yield (full, None, node.lineno) if full in modules else (target, alias.name, node.lineno)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "dvr_mi":
                    yield alias.name, None, node.lineno


def test_imports_of_a_module_and_its_worked_example():
    text = "from .b import x\ndef f():\n    from ..c import d\n    import dvr_mi.e\n"
    path = ROOT / "build" / "layout-example" / "a.py"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    got = list(imports_of("dvr_mi.p.a", path, {"dvr_mi.c.d"}))
    assert got == [("dvr_mi.p.b", "x", 1), ("dvr_mi.c.d", None, 3), ("dvr_mi.e", None, 4)]


def test_every_module_imports():
    """Every module of dvr_mi imports on its own (``make check`` runs this file, so it reaches
    the modules its faster tests do not exercise)."""
    import importlib
    for name in sorted(package_modules()):
        importlib.import_module(name)


def test_no_import_circles_at_any_level():
    """No module imports itself around a circle, counting imports inside functions."""
    modules = package_modules()
    graph = {m: {t for t, _, _ in imports_of(m, p, modules) if t in modules and t != m} for m, p in modules.items()}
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


def allowed_imports():
    """The table of docs/model.md: package -> the packages it may import."""
    text = (ROOT / "docs" / "model.md").read_text()
    table = text.split("<!-- packages: the allowed imports, read by tests/test_layout.py -->")[1]
    table = table.split("<!-- end packages -->")[0]
    allowed = {}
    for row in table.strip().splitlines()[2:]:
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        allowed[cells[0].strip("`")] = {w.strip() for w in cells[2].split(",") if w.strip()}
    return allowed


def package_of(module):
    """The part of the system a module belongs to: its subpackage of dvr_mi, ``cli`` for the
    command line, ``validation`` for the validator, None for the package's own top level."""
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return parts[1] if (PACKAGE / parts[1]).is_dir() or parts[1] == "cli" else None


def test_packages_import_only_what_docs_model_allows():
    allowed = allowed_imports()
    subpackages = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert set(allowed) == (subpackages | {"cli"}) - {"scenes", "presets"}, sorted(allowed)
    modules = package_modules()
    wrong = []
    for name, path in sorted(modules.items()):
        mine = package_of(name)
        for target, _, line in imports_of(name, path, modules):
            theirs = package_of(target)
            if mine in allowed and theirs not in (None, mine) and theirs not in allowed[mine]:
                wrong.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {target}")
            if target.startswith("dvr_mi.validation") and mine != "cli":
                wrong.append(f"{path.relative_to(ROOT)}:{line}: only the command line imports the validator")
    assert not wrong, "\n".join(wrong)


def test_no_module_imports_another_modules_private_names():
    modules = package_modules()
    private = [f"{path.relative_to(ROOT)}:{line}: {target}.{imported}"
               for name, path in sorted(modules.items())
               for target, imported, line in imports_of(name, path, modules)
               if imported and imported.startswith("_") and not imported.startswith("__") and target != name]
    assert not private, "\n".join(private)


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


def test_no_structured_data_is_read_by_nested_position():
    """A value is read by its name, not as ``row[1][3]`` (a named tuple or a dataclass says
    what the second field and its fourth channel are)."""
    import re
    nested = re.compile(r"\b[A-Za-z_]\w*\[\d+\]\[\d+\]")
    found = [f"{path.relative_to(ROOT)}:{n}: {line.strip()}" for path in sorted(PACKAGE.rglob("*.py"))
             for n, line in enumerate(path.read_text().splitlines(), 1)
             if nested.search(line.split("#")[0])]
    assert not found, "\n".join(found)


#: Module-level containers that are not caches of what a render prepares, and why.
MODULE_STATE = {
    ("dvr_mi/render/plugins.py", "_registered"): "the variants whose plugins Mitsuba's registry holds",
}

#: Calls of ``id()`` and what they name (never a cache's key).
ID_CALLS = {
    ("dvr_mi/core/errors.py", "innermost"): "the exceptions one walk of a chain has visited",
    ("dvr_mi/core/interrupts.py", "caused_by_interrupt"): "the exceptions one walk of a chain has visited",
    ("dvr_mi/render/frozen.py", "frame_inputs"): "the objects one walk of a frame's inputs has visited",
    ("dvr_mi/viewer/page.py", "serve_view"): "a trame server's name, one per view",
    ("dvr_mi/viewer/page.py", "run"): "a trame server's name, one per page",
}


def test_no_module_keeps_state_of_renders():
    """What a render prepares belongs to the object that prepares it (the integrator's
    :class:`dvr_mi.core.stores.FrameStore`): no module-level dict, set, list or counter, and no
    key made of ``id()`` (an id is reused once its object is freed)."""
    containers = (ast.Dict, ast.Set, ast.List, ast.DictComp, ast.SetComp, ast.ListComp)
    makers = {"dict", "set", "list", "Counter", "OrderedDict", "defaultdict", "WeakKeyDictionary",
              "WeakValueDictionary", "WeakSet"}
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        tree = ast.parse(path.read_text())
        for node in tree.body:
            value = node.value if isinstance(node, (ast.Assign, ast.AnnAssign)) else None
            targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
            call = value.func if isinstance(value, ast.Call) else None
            name = getattr(call, "id", getattr(call, "attr", None))
            if isinstance(value, containers) and not (getattr(value, "elts", None) or getattr(value, "keys", None)) \
                    or name in makers:
                for t in targets:
                    if (rel, getattr(t, "id", None)) not in MODULE_STATE:
                        found.append(f"{rel}:{node.lineno}: module-level {getattr(t, 'id', t)}")
        within = {}                                   # each id() call: the functions around it
        for func in ast.walk(tree):
            if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for n in ast.walk(func):
                    if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "id":
                        within.setdefault((n.lineno, n.col_offset), set()).add(func.name)
        found += [f"{rel}:{line}: id() in {sorted(names)}" for (line, _), names in sorted(within.items())
                  if not any((rel, name) in ID_CALLS for name in names)]
    assert not found, "\n".join(found)


#: Most parameters of a function (``self`` and ``cls`` not counted; ``*args`` and ``**options``
#: one each).
MAX_PARAMETERS = 7

#: Functions whose signature is another library's (and which).
FOREIGN_SIGNATURES = {
    ("dvr_mi/render/integrator.py", "sample"): "Mitsuba's ADIntegrator.sample",
}


def test_no_function_takes_more_than_seven_parameters():
    """What belongs together travels together (a named tuple or a dataclass says what it is)."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
                if names and names[0] in ("self", "cls"):
                    names = names[1:]
                n = len(names) + (a.vararg is not None) + (a.kwarg is not None)
                if n > MAX_PARAMETERS and (rel, node.name) not in FOREIGN_SIGNATURES:
                    found.append(f"{rel}:{node.lineno}: {node.name} takes {n} parameters")
    assert not found, "\n".join(found)


def deferred_imports():
    """(modules that may be imported inside a function, files that may import the package's own
    modules there) from docs/model.md's table of deferred imports."""
    import re
    text = (ROOT / "docs" / "model.md").read_text()
    table = text.split("<!-- deferred imports: read by tests/test_layout.py -->", 1)[1].split("<!-- end deferred", 1)[0]
    modules, own = set(), set()
    for row in table.strip().splitlines()[2:]:
        imported, by, _ = [c.strip() for c in row.strip("|").split("|")]
        if imported == "the package's own modules":
            own.update(re.findall(r"`([^`]+)`", by))
        else:
            modules.update(re.findall(r"`([^`]+)`", imported))
    return modules, own


def test_imports_inside_functions_are_the_deferred_ones_docs_model_names():
    modules, own = deferred_imports()
    assert "mitsuba" in modules and "dvr_mi/cli.py" in own
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
        for func in ast.walk(ast.parse(path.read_text())):
            if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for n in ast.walk(func):
                if isinstance(n, ast.ImportFrom) and n.level:
                    base = package.split(".")[:len(package.split(".")) - n.level + 1]
                    target = ".".join(base + ([n.module] if n.module else []))
                    if rel not in own and not any(target == m or target.startswith(m + ".") for m in modules):
                        found.append(f"{rel}:{n.lineno}: {func.name} imports {target}")
                elif isinstance(n, (ast.Import, ast.ImportFrom)):
                    names = [n.module] if isinstance(n, ast.ImportFrom) else [a.name for a in n.names]
                    for target in names:
                        if not any(target == m or target.startswith(m + ".") for m in modules):
                            found.append(f"{rel}:{n.lineno}: {func.name} imports {target}")
    assert not found, "\n".join(found)


#: Functions that write into an object they are given, and why that is their job.
WRITES_INTO_ARGUMENTS = {
    ("dvr_mi/distributed/resident.py", "held_by"): "makes the worker's plugin that holds its bricks",
}


def test_no_function_writes_its_result_into_an_argument():
    """A result is returned, not written into an object the caller handed over (``seen.tangent =
    ...``); a parameter the function rebinds first is its own."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        for func in ast.walk(ast.parse(path.read_text())):
            if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)) or (rel, func.name) in WRITES_INTO_ARGUMENTS:
                continue
            a = func.args
            params = {x.arg for x in a.posonlyargs + a.args + a.kwonlyargs} - {"self", "cls"}
            rebound = {n.id for n in ast.walk(func) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
            for n in ast.walk(func):
                targets = n.targets if isinstance(n, ast.Assign) else \
                    [n.target] if isinstance(n, (ast.AugAssign, ast.AnnAssign)) else []
                for t in targets:
                    base = t
                    while isinstance(base, (ast.Attribute, ast.Subscript)):
                        base = base.value
                    if t is not base and isinstance(base, ast.Name) and base.id in params - rebound:
                        found.append(f"{rel}:{n.lineno}: {func.name} writes {ast.unparse(t)}")
    assert not found, "\n".join(found)
