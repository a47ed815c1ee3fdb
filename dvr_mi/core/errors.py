"""One line for an error of a scene: where (file, XML line and column), which plugin, and the
plugin's own message, without the Python traceback Mitsuba embeds in a Python plugin's error."""
from __future__ import annotations

import re

_LOCATION = re.compile(r"(?:At|While loading) (?:string|file)?\s*\"?(?P<file>[^\"(]+?)\"?\s*\(line (?P<line>\d+), col (?P<col>\d+)\):\s*")
_PLUGIN = re.compile(r'failed to instantiate (?P<kind>\w+) plugin of type "(?P<type>[^"]+)":\s*')
_TRACE_LINE = re.compile(r"^\s+(File \"|\^|~)|^\s{4}")


def innermost(exc):
    """The first exception of a chain (``mi.render`` re-raises what the integrator raised as a
    generic 'custom differentiable operation' error, with the real one as its cause); an
    exception raised ``from None`` is its own first."""
    seen = set()
    while id(exc) not in seen:
        seen.add(id(exc))
        inner = exc.__cause__ or (None if exc.__suppress_context__ else exc.__context__)
        if inner is None:
            break
        exc = inner
    return exc


def error_line(exc, scene=None):
    """One line for an error while loading or rendering a scene: the scene file and XML line,
    the plugin, and the plugin's own message, without the Python traceback that Mitsuba embeds
    in the text of an exception raised in a Python plugin's constructor.

    >>> error_line(RuntimeError('[parser.cpp:1718] At s.xml (line 23, col 10): failed to instantiate '
    ...     'medium plugin of type "tfmedium": Traceback (most recent call last):\\n  File "x.py", line 1\\n'
    ...     "ParameterError: tfmedium: unknown parameter 'scal'"))
    "s.xml:23:10: medium plugin 'tfmedium': unknown parameter 'scal'"
    """
    text = str(innermost(exc)).strip()
    text = re.sub(r"\[[\w.]+\.cpp:\d+\]\s*", "", text)                   # [parser.cpp:1718]
    where, plugin = "", ""
    m = _LOCATION.search(text)
    if m:
        where = f"{m['file'].strip()}:{m['line']}:{m['col']}: "
        text = text[:m.start()] + text[m.end():]
    m = _PLUGIN.search(text)
    if m:
        plugin = f"{m['kind']} plugin '{m['type']}': "
        text = text[m.end():]
        if text.startswith("Traceback (most recent call last):"):
            lines = [l for l in text.splitlines()[1:] if l.strip() and not _TRACE_LINE.match(l)]
            text = "\n".join(lines)
            text = re.sub(r"^\w+(Error|Exception|Warning): ", "", text)   # ParameterError: ...
        if text.startswith(f"{m['type']}: "):
            text = text[len(m["type"]) + 2:]
    if not where and scene:
        where = f"{scene}: "
    return (where + plugin + " ".join(text.split())).strip()


