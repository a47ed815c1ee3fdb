"""Transfer-function presets for volumes as they come: CT in Hounsfield units, MRI, and ``auto``.

The presets are ParaView colour-map presets (JSON, ``RGBPoints`` in sRGB, opacity ``Points`` per
millimetre) in this folder, named in the style of 3D Slicer's volume-rendering presets (the
control points are this project's own):

* ``ct-bone``, ``ct-soft-tissue``, ``ct-lung``, ``ct-skin``: absolute, in Hounsfield units;
* ``mr-default``: relative (``"dvr-mi:domain": "foreground"``): x = 0 is the foreground's lower
  edge and x = 1 its 99.5th percentile, both found from the volume's histogram
  (:func:`foreground`), as MRI intensities have no absolute scale;
* ``auto``: built from the histogram of any volume (:func:`auto_transfer_function`): zero
  extinction below the foreground's lower edge, then a ramp to the 99.5th percentile, scaled to
  the volume's size so that a ray through it sees an optical depth of a few units.

:func:`transfer_function_for` turns a name and a volume into a :class:`TransferFunction`.
"""
from __future__ import annotations

import json
import os

import numpy as np

from ..transfer_function import TransferFunction, TransferFunctionError, from_dict, to_paraview

FOLDER = os.path.dirname(os.path.abspath(__file__))

#: Voxels the histogram statistics look at, at most (an even stride through the volume).
HISTOGRAM_VOXELS = 1 << 21

#: ``auto``: the extinction at the top of the ramp times the volume's shortest extent.
AUTO_DEPTH = 12.0


def names():
    """The preset names: the files here and ``auto``."""
    return sorted(f[:-5] for f in os.listdir(FOLDER) if f.endswith(".json")) + ["auto"]


def known(name: str) -> str:
    """A preset's name as :func:`names` spells it (case and ``_`` aside: ``CT_Bone`` is
    ``ct-bone``); raises :class:`TransferFunctionError` naming the presets for another name."""
    key = name.lower().replace("_", "-")
    if key not in names():
        raise TransferFunctionError(f"unknown preset '{name}'; presets: {', '.join(names())}")
    return key


def path_of(name: str) -> str:
    """The JSON file of a file preset (:func:`known` names)."""
    key = known(name)
    if key == "auto":
        raise TransferFunctionError("preset 'auto' is computed from a volume's histogram; it has no file")
    return os.path.join(FOLDER, f"{key}.json")


def sample(array, voxels=HISTOGRAM_VOXELS):
    """The finite values of an even sample of at most ``voxels`` voxels, float64."""
    flat = np.asarray(array).reshape(-1)
    step = max(1, flat.size // voxels)
    values = flat[::step].astype(np.float64)
    return values[np.isfinite(values)]


def otsu(values, bins=256):
    """Otsu's threshold of ``values``: the cut between two classes that maximises the variance
    between them (background and foreground, for a scan in air).

    >>> 0 < float(otsu(np.r_[np.zeros(900), np.full(100, 10.0)])) < 10
    True
    """
    counts, edges = np.histogram(values, bins=bins)
    centres = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(counts)
    w1 = w0[-1] - w0
    m0 = np.cumsum(counts * centres)
    mean0 = m0 / np.maximum(w0, 1)
    mean1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = w0 * w1 * (mean0 - mean1) ** 2
    return edges[int(np.argmax(between[:-1])) + 1]


def foreground(array):
    """(lower edge, 99.5th percentile) of a volume's foreground: Otsu's threshold between the
    0.5th and 99.5th percentiles. Raises :class:`TransferFunctionError` for a constant volume."""
    values = sample(array)
    if values.size == 0:
        raise TransferFunctionError("the volume has no finite values")
    lo, hi = np.percentile(values, [0.5, 99.5])
    if not hi > lo:
        lo, hi = float(values.min()), float(values.max())
    if not hi > lo:
        raise TransferFunctionError(f"the volume holds one value ({lo:g}) in every voxel: no transfer function "
                                    "can show a structure in it")
    inner = values[(values >= lo) & (values <= hi)]
    return float(otsu(inner)), float(hi)


def auto_transfer_function(volume) -> TransferFunction:
    """A transfer function for any volume from its histogram (:func:`foreground`): zero below
    the lower edge t, then extinction rising linearly to ``AUTO_DEPTH / shortest extent`` at
    the 99.5th percentile h; colour from a dark warm red at t to a warm white at h (linear RGB
    at most 0.8: an emission image never saturates)."""
    t, h = foreground(volume.array)
    extent = min(n * s for n, s in zip(volume.resolution, volume.voxel_size))
    top = AUTO_DEPTH / extent
    x = [t + f * (h - t) for f in (0.0, 0.35, 0.7, 1.0)]
    colours = [[0.30, 0.08, 0.05], [0.65, 0.30, 0.15], [0.78, 0.62, 0.42], [0.80, 0.78, 0.72]]
    return TransferFunction(np.array(x), np.array(colours), np.array([t, h]), np.array([0.0, top]))


def transfer_function_for(name: str, volume) -> TransferFunction:
    """The preset ``name`` for ``volume``: ``auto``, a relative preset rescaled to the volume's
    foreground, or an absolute one as it is."""
    if known(name) == "auto":
        return auto_transfer_function(volume)
    return from_dict(document_for(name, volume), source=f"preset '{name}'")


def document_for(name: str, volume) -> list:
    """The preset ``name`` for ``volume`` as a ParaView preset document (what the viewer's
    editor holds): a file preset (rescaled where relative), or ``auto`` written as one
    (:func:`dvr_mi.classification.transfer_function.to_paraview`)."""
    if known(name) == "auto":
        return to_paraview(auto_transfer_function(volume), "auto")
    doc = _document(name)
    if _relative(doc):
        t, h = foreground(volume.array)
        doc = [dict(doc[0], RGBPoints=_rescaled(doc[0]["RGBPoints"], t, h), Points=_rescaled(doc[0]["Points"], t, h))]
    return doc


#: Hounsfield units put air near -1000: CT data in HU has values well below this.
HU_AIR_BELOW = -500.0


def misfit(name: str, volume) -> str | None:
    """Why the preset ``name`` does not fit ``volume``'s units, or None where it may: a CT
    preset (Hounsfield units) on a volume whose units are stated and are not HU, or are not
    stated and whose values never reach air (the 0.5th percentile above :data:`HU_AIR_BELOW`).

    >>> from types import SimpleNamespace as V
    >>> misfit("ct-bone", V(units="", array=np.linspace(0, 255, 1000), source="t1.nii")) is not None
    True
    >>> misfit("ct-bone", V(units="", array=np.linspace(-1024, 2000, 1000), source="ct.nrrd")) is None
    True
    """
    if not known(name).startswith("ct-") or volume.units == "HU":
        return None
    values = sample(volume.array)
    if values.size == 0:
        return None
    lo, hi = np.percentile(values, [0.5, 99.5])
    if volume.units:
        why = f"its values are in {volume.units}"
    elif lo <= HU_AIR_BELOW:
        return None
    else:
        why = f"it states no units and its values ({lo:g} to {hi:g}) never reach air (about -1000 HU)"
    return (f"preset '{known(name)}' is in Hounsfield units (CT) but {why}: the image may be nearly empty; "
            "--preset auto fits any volume")


def from_data(name: str) -> bool:
    """Whether the preset ``name`` is computed from a volume (``auto``, or rescaled to its
    foreground), not used as its file says."""
    return known(name) == "auto" or _relative(_document(name))


def _document(name):
    with open(path_of(name), encoding="utf-8") as f:
        return json.load(f)


def _relative(doc):
    return doc[0].get("dvr-mi:domain") == "foreground"


def _rescaled(flat, lo, hi):
    """ParaView's flat point list, its x (every 4th value) mapped from [0, 1] onto [lo, hi]."""
    out = list(flat)
    for i in range(0, len(out), 4):
        out[i] = lo + out[i] * (hi - lo)
    return out
