"""A volume read once, handed to the ``tfmedium`` of the scene built around it: ``dvr-mi render
VOLUME`` and ``dvr-mi view VOLUME`` read the file to choose its transfer function and camera
(:mod:`dvr_mi.volumes.scene`), then load that scene with the volume they hold
(:func:`load_scene`), so the file is not read twice."""
from __future__ import annotations

import os

import mitsuba as mi

from ..volumes.volume import VolumeData


class ReadVolume(mi.Object):
    """A :class:`dvr_mi.volumes.volume.VolumeData` as a Mitsuba object, so that a scene's
    properties can hold it (``tfmedium``'s ``volume``, set by :func:`load_scene`)."""

    def __init__(self, volume: VolumeData, path: str):
        super().__init__()
        self.volume, self.path = volume, os.path.abspath(path)


def load_scene(xml_path, volume: VolumeData, volume_path, defines=None):
    """The scene of ``xml_path`` as ``mi.load_file`` loads it (``defines``: its ``-D`` values),
    each ``tfmedium`` whose ``filename`` is ``volume_path`` handed ``volume`` instead of reading
    the file (the medium still takes its placement and the rest from the scene)."""
    config = mi.parser.ParserConfig(mi.variant())
    state = mi.parser.parse_file(config, xml_path, **(defines or {}))
    held = ReadVolume(volume, volume_path)
    for node in state.nodes:
        props = node.props
        if props.plugin_name() == "tfmedium" and "filename" in props and \
                os.path.abspath(os.path.join(os.path.dirname(xml_path), props["filename"])) == held.path:
            props["volume"] = held
    mi.parser.transform_all(config, state)
    return mi.parser.instantiate(config, state)
