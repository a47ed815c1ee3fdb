"""The whole frame from the bricks' parts for each blend mode of ``dvr``
(:mod:`dvr_mi.rules.projection`).

A brick renders its own part of every ray. The composite's parts, and the isosurface's (a hit is
opaque: T = 0 there), composite 'over' in visibility order
(:func:`dvr_mi.distributed.bricked.composite_pieces`). A projection's and the X-ray's parts are
no colours yet: each brick returns the state of its part (:data:`dvr_mi.rules.projection.BRICK_FIELDS`:
the largest and smallest value, the data's integral and the length it covers; the optical
depth), which :func:`combine` reduces over the bricks in any order (``max``, ``min``, sums) to
the whole ray's, and :func:`finish` turns into the pixel as a single render does: the transfer
function's colour of the value (float64, :meth:`dvr_mi.classification.transfer_function.TransferFunction.evaluate`)
or its grey through the window, the background where the ray met no data; the X-ray's
background times exp(-depth), or the depth's grey.
"""
from __future__ import annotations

import numpy as np

from ..rules.projection import BRICK_FIELDS

#: How two parts of a ray combine, per field, and the field of a ray that met nothing.
REDUCE = {"vmax": np.maximum, "vmin": np.minimum, "total": np.add, "length": np.add, "tau": np.add}
START = {"vmax": -np.inf, "vmin": np.inf, "total": 0.0, "length": 0.0, "tau": 0.0}

#: Channels of a brick's pixels before its fields: L (r, g, b), T, t_entry.
FIRST_FIELD = 5


def reduces(blend) -> bool:
    """Whether the bricks' parts of ``blend`` reduce (:func:`combine`) rather than composite 'over'."""
    return bool(BRICK_FIELDS[blend])


def combine(pieces, background, blend, window=None, tf=None):
    """The frame (H, W, 3) of ``blend`` from the bricks' :class:`dvr_mi.distributed.resident.Piece` s of
    one pass and the background's (its radiance: the pixel of a ray that meets no data):
    their fields reduced (:data:`REDUCE`), then :func:`finish`.

    Worked numbers: a maximum over two bricks whose parts of a ray saw values up to 0.3 and 0.7
    (lengths 1 and 2) is 0.7; their average (integrals 0.2 and 1.0) is 1.2 / 3 = 0.4."""
    names = BRICK_FIELDS[blend]
    bg = np.asarray(background.pixels, np.float64)[..., :3]
    state = {n: np.full(bg.shape[:2], START[n]) for n in names}
    for p in pieces:
        if p.pixels is None:
            continue
        (r, c), (h, w) = p.offset, p.pixels.shape[:2]
        fields = np.asarray(p.pixels[..., FIRST_FIELD:FIRST_FIELD + len(names)], np.float64)
        met = fields[..., names.index("length")] > 0.0 if "length" in names else np.ones((h, w), bool)
        for k, n in enumerate(names):
            part = state[n][r:r + h, c:c + w]
            part[...] = REDUCE[n](part, np.where(met, fields[..., k], START[n]))
    return finish(blend, state, bg, window, tf).astype(np.float32)


def finish(blend, state, background, window=None, tf=None):
    """The pixels (H, W, 3, float64) of a ray's whole ``state`` (:func:`combine`): ``window``
    (lo, hi) or None, ``tf`` the transfer function whose colour a value has."""
    if blend == "additive":
        tau = state["tau"][..., None]
        if window is not None:
            return np.repeat(grey(tau, window), 3, axis=-1)
        return np.exp(-tau) * background
    length = state["length"]
    hit = length > 0.0
    if blend == "maximum":
        value = state["vmax"]
    elif blend == "minimum":
        value = state["vmin"]
    else:
        value = state["total"] / np.where(hit, length, 1.0)
    value = np.where(hit, value, 0.0)
    colour = np.repeat(grey(value, window)[..., None], 3, axis=-1) if window is not None else tf.evaluate(value)[0]
    return np.where(hit[..., None], colour, background)


def grey(value, window):
    """The grey of ``value`` through ``window`` (lo, hi), clamped to [0, 1]
    (:func:`dvr_mi.rules.projection.grey`'s, in numpy).

    >>> float(grey(0.5, (0.0, 2.0)))
    0.25
    """
    lo, hi = window
    return np.clip((np.asarray(value, np.float64) - lo) / (hi - lo), 0.0, 1.0)
