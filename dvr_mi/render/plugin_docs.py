"""The plugins' parameter tables, from one source: the ``.. pluginparameters::`` block of each
plugin's docstring (Mitsuba's own format), rendered as the Markdown tables of the README.

``python -m dvr_mi.render.plugin_docs README.md`` rewrites the README's tables between the markers
``<!-- parameters: NAME -->`` and ``<!-- end parameters -->``; ``--check`` only reports (exit 1)
where the file and the docstrings disagree (the test suite runs it).

>>> rows = parameter_rows('''
...     .. pluginparameters::
...
...      * - step_size
...        - |float|
...        - Ray-marching step. (Default: 0.5)
... ''')
>>> rows
[('step_size', 'float', '0.5', 'Ray-marching step.')]
>>> markdown_table(rows).splitlines()[2]
'| `step_size` | float | 0.5 | Ray-marching step. |'
"""
from __future__ import annotations

import re
import sys
import argparse

_SUBSTITUTIONS = {"|true|": "true", "|false|": "false"}
_BLOCK = re.compile(r"<!-- parameters: (?P<name>\w+) -->\n.*?<!-- end parameters -->", re.S)


def _plain(text):
    """RST inline markup as Markdown: ``x`` -> `x`, |float| -> float, ``:mod:`` roles -> their name."""
    for k, v in _SUBSTITUTIONS.items():
        text = text.replace(k, v)
    text = re.sub(r":\w+:`([^`]+)`", r"`\1`", text)
    text = text.replace("``", "`")
    text = re.sub(r"\|([\w ]+)\|", r"\1", text)
    return " ".join(text.split())


def parameter_rows(doc):
    """[(name, type, default, meaning)] of the first ``.. pluginparameters::`` block of ``doc``."""
    lines = doc.splitlines()
    start = next(i for i, l in enumerate(lines) if l.strip() == ".. pluginparameters::")
    items, current = [], None
    for line in lines[start + 1:]:
        s = line.strip()
        if s.startswith("* - "):
            current = [s[4:]]
            items.append(current)
        elif s.startswith("- ") and current is not None:
            current.append(s[2:])
        elif s and current is not None and len(line) - len(line.lstrip()) > 4:
            current[-1] += " " + s
        elif s and current is not None:
            break                                       # the text after the table
    rows = []
    for name, kind, meaning in items:
        meaning = _plain(meaning)
        m = re.search(r"\s*\((?:Default|default): ([^()]*(?:\([^()]*\)[^()]*)*)\)\.?$", meaning)
        default = "-"
        if m:
            default, meaning = m.group(1).strip(), meaning[:m.start()].rstrip()
        if meaning.endswith("(Required)") or meaning.endswith("(Required)."):
            default, meaning = "required", meaning.rsplit("(Required)", 1)[0].rstrip()
        rows.append((_plain(name), _plain(kind), default, meaning))
    return rows


def markdown_table(rows):
    lines = ["| name | type | default | meaning |", "|---|---|---|---|"]
    for name, kind, default, meaning in rows:
        names = ", ".join(f"`{n.strip()}`" if not n.startswith("(") else n for n in name.split(","))
        lines.append(f"| {names} | {kind} | {default} | {meaning} |")
    return "\n".join(lines)


def plugin_tables():
    """{plugin name: its Markdown parameter table}, from the plugin classes' docstrings."""
    from .integrator import DVRIntegrator
    from ..media.tfmedium import TFMedium
    return {"dvr": markdown_table(parameter_rows(DVRIntegrator.__doc__)),
            "tfmedium": markdown_table(parameter_rows(TFMedium.__doc__))}


def refreshed(text, tables):
    """``text`` with each marked table replaced by the plugin's own."""
    def block(m):
        return f"<!-- parameters: {m['name']} -->\n{tables[m['name']]}\n<!-- end parameters -->"
    return _BLOCK.sub(block, text)


def main(argv=None):
    import dvr_mi  # noqa: F401  (LLVM check)
    import mitsuba as mi
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--check", action="store_true", help="report differences, change nothing")
    args = ap.parse_args(argv)
    if not mi.variant():
        mi.set_variant("llvm_ad_rgb")
    text = open(args.file).read()
    new = refreshed(text, plugin_tables())
    if args.check:
        if new != text:
            print(f"{args.file}: the parameter tables differ from the plugins' docstrings; "
                  f"run python -m dvr_mi.render.plugin_docs {args.file}", file=sys.stderr)
            return 1
        return 0
    with open(args.file, "w") as f:
        f.write(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
