"""The viewer's scene as a Mitsuba XML document: what it was loaded from, and what Save scene
writes.

The viewer loads every source as an XML file (a volume file through the scene ``dvr-mi render
VOLUME`` makes, :mod:`dvr_mi.volumes.scene`). :class:`SceneFile` reads that document's defaults
(with the ``-D`` values), the ``dvr`` integrator's properties, and writes it back with the
viewer's camera, image size, samples, integrator settings, background, light and transfer
function, the paths made absolute, so that ``dvr-mi render`` of the written file renders the
viewer's still frame.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from typing import NamedTuple

from ..core.outputs import write_text

#: XML tags of Mitsuba's property values.
VALUE_TAGS = ("float", "integer", "boolean", "string")


class SavedView(NamedTuple):
    """What :meth:`SceneFile.write` puts in a scene: the sensor's ``to_world`` (4x4), ``fov``, film
    ``size`` (square) and ``spp``; the ``dvr`` integrator's properties ``integrator`` (replacing
    its own); the ``tfmedium``'s ``transfer_function`` (a JSON path); the constant emitter's
    ``background`` (rgb) and the directional emitter's ``light`` direction where given."""
    to_world: list
    fov: float
    size: int
    spp: int
    integrator: dict
    transfer_function: str
    background: tuple = None
    light: tuple = None


class SceneFileError(ValueError):
    """A scene the viewer cannot show or save (its message names the element)."""


class SceneFile:
    """A Mitsuba scene document (``path``), with ``defines`` (the ``-D`` values) over its
    ``<default>`` elements."""

    def __init__(self, path, defines=None):
        self.path = os.path.abspath(path)
        self.folder = os.path.dirname(self.path)
        try:
            self.tree = ET.parse(self.path)
        except (OSError, ET.ParseError) as e:
            raise SceneFileError(f"scene file '{path}': {e}") from None
        self.root = self.tree.getroot()
        self.defines = {k: str(v) for k, v in (defines or {}).items()}
        self.defaults = {d.get("name"): d.get("value") for d in self.root.findall("default")}
        self.defaults.update(self.defines)

    def value(self, text):
        """A property's text with ``$name`` replaced by its default (or ``-D`` value)."""
        if text and text.startswith("$") and text[1:] in self.defaults:
            return self.defaults[text[1:]]
        return text

    def element(self, tag, plugin):
        """The first ``<tag type="plugin">`` of the scene (e.g. ``integrator``, ``dvr``), or None."""
        return next((e for e in self.root.iter(tag) if e.get("type") == plugin), None)

    def properties(self, element) -> dict:
        """``{name: value}`` of an element's direct scalar properties (defaults substituted,
        typed: float, int, bool or str)."""
        out = {}
        for child in element if element is not None else ():
            if child.tag in VALUE_TAGS and child.get("name"):
                text = self.value(child.get("value"))
                out[child.get("name")] = {"float": float, "integer": int, "boolean": lambda t: t.lower() == "true",
                                          "string": str}[child.tag](text)
        return out

    def write(self, path, view: SavedView):
        """Write the scene to ``path`` with the ``view`` (:class:`SavedView`). Volume and
        transfer-function paths become absolute (the file may go to another folder)."""
        to_world, fov, size, spp, integrator, transfer_function, background, light = view
        root = ET.fromstring(ET.tostring(self.root))
        for d in root.findall("default"):
            if d.get("name") in self.defines:
                d.set("value", self.defines[d.get("name")])
        self._absolute_paths(root)
        sensor = next(iter(root.iter("sensor")), None)
        if sensor is None:
            raise SceneFileError(f"scene file '{self.path}': no <sensor> to save the camera in")
        for t in sensor.findall("transform"):
            if t.get("name") == "to_world":
                sensor.remove(t)
        transform = ET.SubElement(sensor, "transform", name="to_world")
        ET.SubElement(transform, "matrix", value=" ".join(f"{float(v):.9g}" for row in to_world for v in row))
        _set(sensor, "float", "fov", f"{fov:.9g}")
        _drop(sensor, "float", "x_fov")
        film = next(iter(sensor.iter("film")), None) or ET.SubElement(sensor, "film", type="hdrfilm")
        _set(film, "integer", "width", str(size))
        _set(film, "integer", "height", str(size))
        sampler = next(iter(sensor.iter("sampler")), None) or ET.SubElement(sensor, "sampler", type="independent")
        _set(sampler, "integer", "sample_count", str(spp))
        integ = next((e for e in root.iter("integrator")), None)
        if integ is None or integ.get("type") != "dvr":
            raise SceneFileError(f"scene file '{self.path}': the viewer saves a scene whose integrator is 'dvr'")
        for child in list(integ):
            if child.tag in VALUE_TAGS:
                integ.remove(child)
        for name, v in integrator.items():
            tag = ("boolean" if isinstance(v, bool) else "integer" if isinstance(v, int)
                   else "float" if isinstance(v, float) else "string")
            _set(integ, tag, name, str(v).lower() if isinstance(v, bool) else (f"{v:.9g}" if tag == "float" else str(v)))
        medium = next((e for e in root.iter("medium") if e.get("type") == "tfmedium"), None)
        if medium is None:
            raise SceneFileError(f"scene file '{self.path}': no tfmedium to save the transfer function in")
        _set(medium, "string", "transfer_function", os.path.abspath(transfer_function))
        if background is not None:
            env = next((e for e in root.iter("emitter") if e.get("type") == "constant"), None)
            if env is not None:
                for child in list(env):
                    if child.get("name") == "radiance":
                        env.remove(child)
                ET.SubElement(env, "rgb", name="radiance", value=", ".join(f"{float(c):.9g}" for c in background))
        if light is not None:
            sun = next((e for e in root.iter("emitter") if e.get("type") == "directional"), None)
            if sun is not None:
                for child in list(sun):
                    if child.get("name") in ("direction", "to_world"):
                        sun.remove(child)
                ET.SubElement(sun, "vector", name="direction", value=", ".join(f"{float(c):.9g}" for c in light))
        ET.indent(root)
        text = ET.tostring(root, encoding="unicode")
        write_text(path, text + "\n")
        return path

    def _absolute_paths(self, root):
        """Relative ``filename`` / ``transfer_function`` strings (and the defaults they name)
        as absolute paths from this file's folder."""
        def absolute(text):
            return text if not text or os.path.isabs(text) or ":" in text.split("/")[0] else \
                os.path.normpath(os.path.join(self.folder, text))
        named = set()
        for e in root.iter("string"):
            if e.get("name") in ("filename", "transfer_function"):
                v = e.get("value") or ""
                if v.startswith("$"):
                    named.add(v[1:])
                elif os.path.exists(os.path.join(self.folder, v)):
                    e.set("value", absolute(v))
        for d in root.findall("default"):
            v = d.get("value") or ""
            if d.get("name") in named and os.path.exists(os.path.join(self.folder, v)):
                d.set("value", absolute(v))


def _set(element, tag, name, value):
    """Set the property ``name`` of ``element`` (replacing one of that name)."""
    _drop(element, None, name)
    child = ET.Element(tag, name=name, value=value)
    element.insert(0, child)
    return child


def _drop(element, tag, name):
    for child in list(element):
        if child.get("name") == name and (tag is None or child.tag == tag):
            element.remove(child)
