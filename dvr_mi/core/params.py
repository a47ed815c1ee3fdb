"""Typed, validated reading of Mitsuba plugin properties.

``mi.Properties.get`` does no type checking (``<string name="step_size" value="abc"/>`` comes back
as ``'abc'``) and Mitsuba's own message for a misspelled name does not say which names exist.
:class:`PropReader` gives every plugin of this package one way to read its parameters, and one
message format: ``<plugin>: parameter '<name>' <what was wrong>; <what is allowed>``.
"""
from __future__ import annotations

import difflib
import math
import dataclasses


class ParameterError(ValueError):
    """A plugin parameter has a wrong type or value (the message names it and what is allowed)."""


def _type_name(props, name: str) -> str:
    return str(props.type(name)).split(".")[-1].lower()


class PropReader:
    """Reads the parameters of one plugin instance and remembers which names it knows.

    Call :meth:`finish` at the end of the plugin constructor: it rejects every property that no
    getter asked for, suggesting the closest known name.
    """

    def __init__(self, props, plugin: str, ignore: tuple[str, ...] = ()):
        self.props = props
        self.plugin = plugin
        self.known: list[str] = list(ignore)
        for name in ignore:
            if name in props:
                props.mark_queried(name)

    # -- helpers -------------------------------------------------------------------------------
    def error(self, name: str, what: str) -> ParameterError:
        return ParameterError(f"{self.plugin}: parameter '{name}' {what}")

    def _raw(self, name: str, kinds: tuple[str, ...], expected: str):
        self.known.append(name)
        if name not in self.props:
            return None
        kind = _type_name(self.props, name)
        value = self.props.get(name)
        if kind not in kinds:
            raise self.error(name, f"must be {expected}, got {kind} {value!r}")
        return value

    # -- getters -------------------------------------------------------------------------------
    def float(self, name, default, *, minimum=None, maximum=None, exclusive_minimum=False,
              allow_inf=False):
        value = self._raw(name, ("float", "integer"), "a number")
        if value is None:
            return default
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise self.error(name, f"must be a finite number, got {value}")
        low_ok = minimum is None or (value > minimum if exclusive_minimum else value >= minimum)
        if not low_ok or (maximum is not None and value > maximum):
            lo = "" if minimum is None else (f"> {minimum}" if exclusive_minimum else f">= {minimum}")
            hi = "" if maximum is None else f"<= {maximum}"
            raise self.error(name, f"must be {' and '.join(x for x in (lo, hi) if x)}, got {value}")
        return value

    def int(self, name, default, *, minimum=None, maximum=None):
        value = self._raw(name, ("integer",), "an integer")
        if value is None:
            return default
        value = int(value)
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            rng = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
            raise self.error(name, f"must be an integer {rng}, got {value}")
        return value

    def colour(self, name, default, *, minimum=0.0):
        """A ``<float>`` (grey) or ``<rgb>`` property: a float or an (r, g, b) tuple, each >= minimum."""
        value = self._raw(name, ("float", "integer", "color"), "a number or an rgb colour")
        if value is None:
            return default
        vals = [float(value)] if isinstance(value, (int, float)) else [float(value[i]) for i in range(3)]
        if any(not math.isfinite(v) or v < minimum for v in vals):
            raise self.error(name, f"must be finite and >= {minimum}, got {vals}")
        return vals[0] if len(vals) == 1 else tuple(vals)

    def bool(self, name, default):
        value = self._raw(name, ("bool",), "a boolean (true or false)")
        return default if value is None else bool(value)

    def string(self, name, default):
        value = self._raw(name, ("string",), "a string")
        return default if value is None else str(value)

    def transform(self, name):
        """A ``<transform>`` property (Mitsuba's ScalarAffineTransform4d) or None."""
        return self._raw(name, ("transform",), "a transform")

    def enum(self, name, default, allowed):
        value = self.string(name, None)
        if value is None:
            return default
        if value not in allowed:
            hint = difflib.get_close_matches(value, allowed, n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise self.error(name, f"is '{value}'{extra}; allowed values: "
                                   + ", ".join(f"'{a}'" for a in allowed))
        return value

    def object(self, name, cls=None, expected="an object"):
        self.known.append(name)
        if name not in self.props:
            return None
        kind = _type_name(self.props, name)
        value = self.props.get(name)
        if kind != "object" or (cls is not None and not isinstance(value, cls)):
            raise self.error(name, f"must be {expected}, got {kind} {value!r}")
        return value

    def finish(self):
        """Reject parameters that no getter asked for (misspelled or unsupported names)."""
        unknown = [k for k in self.props.unqueried() if k not in self.known]
        if not unknown:
            return
        msgs = []
        for name in unknown:
            hint = difflib.get_close_matches(name, self.known, n=1)
            msgs.append(f"'{name}'" + (f" (did you mean '{hint[0]}'?)" if hint else ""))
        raise ParameterError(
            f"{self.plugin}: unknown parameter {', '.join(msgs)}; known parameters: "
            + ", ".join(sorted(set(self.known))))


def finite_numbers(text):
    """The numbers of a parameter's string, separated by spaces or commas; None where one of
    them is not a finite number.

    Worked example: ``finite_numbers("1, 2.5 -3")`` is [1.0, 2.5, -3.0]; ``finite_numbers("1
    inf")`` is None."""
    try:
        values = [float(v) for v in str(text).replace(",", " ").split()]
    except ValueError:
        return None
    return values if all(math.isfinite(v) for v in values) else None


def options_of(cls, caller, options):
    """``cls(**options)`` (a dataclass of keyword options), an unknown name refused with the
    ones there are: ``options_of(Serving, "Viewer", {"prot": 1})`` raises TypeError "Viewer:
    unknown option 'prot'; the options are port, host, ..."."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise TypeError(f"{caller}: unknown option {', '.join(map(repr, unknown))}; the options are {', '.join(names)}")
    return cls(**options)
