"""Transfer functions: data value -> (linear RGB colour, extinction per world unit).

A :class:`TransferFunction` is two piecewise-linear functions of the data value ``x`` (in data
units): a colour with control points ``color_x -> color_rgb`` (linear RGB in [0, 1]) and an
extinction ``sigma_x -> sigma`` (per world unit, >= 0). Outside the control points both are clamped
to the end values, as ParaView does.

Sources, all through :func:`load_transfer_function`:

* inline text: ``"x r g b a; x r g b a; ..."`` (``a`` = extinction per world unit);
* our JSON format (``{"format": "dvr-mi/transfer-function", ...}``, see README);
* ParaView colour-map presets (``RGBPoints`` in sRGB, opacity ``Points`` per unit distance,
  converted with sigma = -ln(1 - a) / unit). VTK interpolates opacity between the points, so
  the conversion samples it densely; a preset with ``"dvr-mi:between-points": "extinction"``
  (what the viewer writes) is read with the extinction linear between its points instead: the
  same at every point, a few control points (which ``split`` needs), and ParaView ignores the key.

This module is numpy-only (float64): :meth:`TransferFunction.evaluate` is the exact reference, and
:func:`compile_transfer_function` turns a transfer function, once, into the form the renderer reads
(:class:`CompiledTransferFunction`: control points, lookup-table layout, extinction support).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from fractions import Fraction

import numpy as np


class TransferFunctionError(ValueError):
    """A transfer function is malformed (message says where and what is allowed)."""


#: Opacity that ParaView's per-unit-distance opacity is clamped to before the -ln(1 - a)
#: conversion (a = 1 would be an infinite extinction).
MAX_OPACITY = 1.0 - 1e-6

#: Samples of a ParaView opacity function converted to extinction (between them, linear).
PARAVIEW_OPACITY_SAMPLES = 4097

#: The key (and value) of a ParaView preset whose extinction is linear between its opacity points.
BETWEEN_POINTS, EXTINCTION = "dvr-mi:between-points", "extinction"


@dataclass(frozen=True)
class TransferFunction:
    color_x: np.ndarray      # (N,) increasing data values
    color_rgb: np.ndarray    # (N, 3) linear RGB in [0, 1]
    sigma_x: np.ndarray      # (M,) increasing data values
    sigma: np.ndarray        # (M,) extinction per world unit, >= 0

    def __post_init__(self):
        _check_points("colour", self.color_x)
        _check_points("extinction", self.sigma_x)
        if self.color_rgb.shape != (len(self.color_x), 3):
            raise TransferFunctionError("transfer function: colour points need 3 values (r g b)")
        if np.any(~np.isfinite(self.color_rgb)) or np.any(self.color_rgb < 0) or np.any(self.color_rgb > 1):
            raise TransferFunctionError(
                "transfer function: colour values must be linear RGB in [0, 1], got "
                f"min {self.color_rgb.min():g}, max {self.color_rgb.max():g}")
        if np.any(~np.isfinite(self.sigma)) or np.any(self.sigma < 0):
            bad = self.sigma[~(np.isfinite(self.sigma) & (self.sigma >= 0))][0]
            raise TransferFunctionError(
                f"transfer function: extinction (opacity) must be finite and >= 0, got {bad:g}")

    # -- evaluation ----------------------------------------------------------------------------
    @property
    def x_range(self) -> tuple[float, float]:
        """Data range covered by the control points (the lookup table spans it)."""
        lo = min(self.color_x[0], self.sigma_x[0])
        hi = max(self.color_x[-1], self.sigma_x[-1])
        return float(lo), float(hi) if hi > lo else float(lo) + 1.0

    @property
    def max_sigma(self) -> float:
        return float(self.sigma.max())

    def evaluate(self, x):
        """Exact piecewise-linear lookup in float64: returns (rgb (..., 3), sigma (...)).

        >>> tf = parse_inline("0 0 0 0 0; 1 1 0.5 0 4")
        >>> rgb, s = tf.evaluate(np.array([0.25, 2.0]))
        >>> rgb.tolist(), s.tolist()
        ([[0.25, 0.125, 0.0], [1.0, 0.5, 0.0]], [1.0, 4.0])
        """
        x = np.asarray(x, dtype=np.float64)
        rgb = np.stack([_interp(x, self.color_x, self.color_rgb[:, c]) for c in range(3)], -1)
        return rgb, self.extinction(x)

    def extinction(self, x):
        """The extinction alone at data values x (float64): :meth:`evaluate`'s second output."""
        return _interp(np.asarray(x, dtype=np.float64), self.sigma_x, self.sigma)

    def table_size(self, min_size: int, max_denominator: int = 1 << 16) -> int:
        """Entries of the lookup table: at least ``min_size``, and if the control points lie on a
        common grid over :attr:`x_range` (up to 2^16 cells) a multiple of it plus one, so that every
        control point falls on an entry and the piecewise-linear table is exact.

        >>> parse_inline("0 0 0 0 0; 0.5 1 1 1 1; 1 0 0 0 0").table_size(4096)
        4097
        """
        x0, x1 = self.x_range
        cells = 1
        for x in np.concatenate([self.color_x, self.sigma_x]):
            f = (x - x0) / (x1 - x0)
            q = Fraction(f).limit_denominator(max_denominator)
            if abs(float(q) - f) > 1e-12:
                return min_size
            cells = cells * q.denominator // math.gcd(cells, q.denominator)
            if cells > max_denominator:
                return min_size
        return cells * -(-(min_size - 1) // cells) + 1

    def table(self, size: int) -> tuple[float, float, np.ndarray]:
        """Dense table of ``size`` entries at evenly spaced x over :attr:`x_range` (both ends
        included): returns (x0, x1, rgba (size, 4)), column 3 the extinction."""
        x0, x1 = self.x_range
        x = np.linspace(x0, x1, size)
        rgb, s = self.evaluate(x)
        return x0, x1, np.concatenate([rgb, s[:, None]], axis=1)

    def table_error(self, size: int) -> float:
        """Largest relative extinction error of the ``size``-entry table between entries (it is
        exact at entries; a step narrower than one entry is smeared over one entry)."""
        x0, x1, rgba = self.table(size)
        fine = np.linspace(x0, x1, 16 * (size - 1) + 1)
        approx = np.interp(fine, np.linspace(x0, x1, size), rgba[:, 3])
        exact = self.evaluate(fine)[1]
        return float(np.max(np.abs(approx - exact)) / max(self.max_sigma, 1e-30))


def _merged_knots(a, b):
    """The sorted union of two sorted knot lists, each x as often as in the list holding it more
    often (a step, two points at one x, stays a step)."""
    out = []
    for x in np.union1d(a, b):
        out += [x] * max(int(np.sum(a == x)), int(np.sum(b == x)))
    return np.array(out, np.float64)


def _values_at(knots, xp, fp):
    """fp (on knots xp) at ``knots`` (a superset of xp): a knot of xp takes its own value (the
    k-th occurrence of a repeated x the k-th value), any other the interpolated one."""
    out = _interp(knots, xp, fp)
    for x in np.unique(xp):
        where_k, where_p = np.flatnonzero(knots == x), np.flatnonzero(xp == x)
        out[where_k[:len(where_p)]] = fp[where_p]
        out[where_k[len(where_p):]] = fp[where_p[-1]]
    return out


def control_points(tf: TransferFunction):
    """(x (n,), values (n, 4) = r, g, b, extinction): the transfer function on one set of
    control points, the union of its colour and extinction points. The piecewise-linear function
    through them is the transfer function itself.

    >>> x, v = control_points(from_dict({"color": [[0, 0, 0, 0], [1, 1, 1, 1]], "extinction": [[0.5, 2]]}))
    >>> x.tolist(), v[:, 3].tolist(), v[1, :3].tolist()
    ([0.0, 0.5, 1.0], [2.0, 2.0, 2.0], [0.5, 0.5, 0.5])
    """
    x = _merged_knots(tf.color_x, tf.sigma_x)
    rgb = np.stack([_values_at(x, tf.color_x, tf.color_rgb[:, c]) for c in range(3)], -1)
    return x, np.concatenate([rgb, _values_at(x, tf.sigma_x, tf.sigma)[:, None]], axis=1)


def from_control_points(x, values) -> TransferFunction:
    """The transfer function through control points x with values (n, 4) (r, g, b, extinction),
    checked as any other (colours in [0, 1], extinction >= 0)."""
    x, values = np.asarray(x, np.float64), np.asarray(values, np.float64)
    if values.shape != (len(x), 4):
        raise TransferFunctionError(f"transfer function: values must have shape ({len(x)}, 4) "
                                    f"(r, g, b, extinction per control point), got {values.shape}")
    return TransferFunction(x, values[:, :3], x.copy(), values[:, 3])


def interpolation_weights(xp, x):
    """(i, w) such that f(x) = (1 - w) f[i] + w f[i + 1] is the piecewise-linear function through
    knots xp (values f), clamped outside them and right-continuous at a step, as np.interp.

    >>> i, w = interpolation_weights(np.array([0.0, 1.0, 3.0]), np.array([-1.0, 0.5, 2.0, 5.0]))
    >>> i.tolist(), w.tolist()
    ([0, 0, 1, 1], [0.0, 0.5, 0.5, 1.0])
    """
    xp, x = np.asarray(xp, np.float64), np.asarray(x, np.float64)
    if len(xp) == 1:
        return np.zeros(len(x), np.int64), np.zeros(len(x))
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    span = xp[i + 1] - xp[i]
    w = np.where(span > 0, (x - xp[i]) / np.where(span > 0, span, 1.0), 1.0)
    return i, np.clip(w, 0.0, 1.0)


def _interp(x, xp, fp):
    if len(xp) == 1:
        return np.full(np.shape(x), fp[0], dtype=np.float64)
    # np.interp takes the right value at duplicated x (a zero-width step): fine for a step.
    return np.interp(x, xp, fp)


def _check_points(what, xs):
    if xs.ndim != 1 or len(xs) == 0:
        raise TransferFunctionError(f"transfer function: no {what} control points")
    if np.any(~np.isfinite(xs)):
        raise TransferFunctionError(f"transfer function: {what} control point x values must be finite")
    if np.any(np.diff(xs) < 0):
        i = int(np.argmax(np.diff(xs) < 0))
        raise TransferFunctionError(
            f"transfer function: {what} control points must be sorted by x (non-decreasing); "
            f"point {i + 2} has x={xs[i + 1]:g} after x={xs[i]:g}")


# -- the renderer's form ------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CompiledTransferFunction:
    """A transfer function in the form the renderer reads, built once per transfer function
    (:func:`compile_transfer_function`, float64, on the host): ``tfmedium`` makes its device
    arrays from it, the macrocells (:mod:`dvr_mi.space.skipping`) and pre-integration
    (:mod:`dvr_mi.rules.preintegrated.tables`) read it.

    * ``tf``: the transfer function itself (the float64 reference);
    * ``x``, ``values``: its control points on one set of x (colour and extinction points
      merged, :func:`control_points`) and r, g, b, extinction there;
    * ``x_range``: the data range the lookup table spans;
    * ``entries``: the table's entries over it (every control point on an entry where they lie on
      a common grid, :meth:`TransferFunction.table_size`);
    * ``texels``: the texture's size, the power of two >= entries (the tail repeats the last
      entry), so that transfer functions of different table sizes share one kernel;
    * ``lower``, ``upper``, ``weight``: each texel as the blend (1 - w) v[lower] + w v[upper] of
      two control points (a table that is differentiable in the values);
    * ``support``: (lo, hi), the open data interval outside which the table's extinction is
      exactly 0 (:func:`extinction_support`); ``max_sigma``: its largest extinction;
    * ``zero_runs``: the data intervals where the extinction is exactly 0 (:func:`zero_runs`),
      which decide the empty macrocells.
    """
    tf: TransferFunction
    x: np.ndarray
    values: np.ndarray
    x_range: tuple
    entries: int
    texels: int
    lower: np.ndarray
    upper: np.ndarray
    weight: np.ndarray
    support: tuple
    max_sigma: float
    zero_runs: tuple

    def texture_coordinate(self) -> tuple[float, float]:
        """(k, offset): data value s sits at texture coordinate s k + offset (entries at
        x0 + i (x1 - x0) / (entries - 1), texel centres at (i + 0.5) / texels)."""
        x0, x1 = self.x_range
        k = (self.entries - 1) / (self.texels * (x1 - x0))
        return k, 0.5 / self.texels - x0 * k


def compile_transfer_function(tf: TransferFunction, min_entries: int) -> CompiledTransferFunction:
    """The :class:`CompiledTransferFunction` of ``tf`` with a lookup table of at least
    ``min_entries`` entries.

    Worked numbers: "0 0 0 0 0; 0.5 1 1 1 1; 1 0 0 0 0" with 4 entries at least gives 5 entries
    (the control points on a grid of halves: 4 cells) in 8 texels, support (-inf, inf) (the
    extinction is non-zero within one entry of both ends), texture coordinate 0.5 s + 0.0625.
    """
    x, values = control_points(tf)
    x0, x1 = tf.x_range
    n = tf.table_size(min_entries)
    N = 1 << max(int(n - 1).bit_length(), 1)
    entries = np.linspace(x0, x1, n)
    i, w = interpolation_weights(x, entries)
    i, w = np.concatenate([i, np.repeat(i[-1:], N - n)]), np.concatenate([w, np.repeat(w[-1:], N - n)])
    # the upper control point of each entry: the last one for a one-point transfer function
    # (reading past the values array read stray memory: a NaN now and then in the image)
    upper = np.minimum(i + 1, len(x) - 1)
    # the support from the float64 function at the entries: where it is 0 so is the float32
    # blend of the same two control points (the converse may fail only by underflow: safe)
    return CompiledTransferFunction(tf, x, values, (x0, x1), n, N, i, upper, w,
                                    extinction_support(tf.extinction(entries), x0, x1), tf.max_sigma,
                                    tuple(zero_runs(tf.sigma_x, tf.sigma)))


def extinction_support(sigma_table, x0, x1):
    """(lo, hi): the data values outside the open interval (lo, hi) have extinction exactly 0 in
    a lookup table of entries ``sigma_table`` evenly spaced over [x0, x1] (linear between
    entries, clamped at the ends), with one entry of margin each way for the rounding of the
    table coordinate; +-inf where the non-zero entries reach an end; (inf, -inf) for a table
    of zeros.

    Worked numbers: entries [0, 0, 0, 1, 0, 0, 0, 0] over [0, 7] give (1, 5)."""
    nz = np.flatnonzero(np.asarray(sigma_table) > 0)
    if nz.size == 0:
        return math.inf, -math.inf
    n = len(sigma_table)
    step = (x1 - x0) / (n - 1)
    lo = -math.inf if nz[0] <= 1 else x0 + (nz[0] - 2) * step
    hi = math.inf if nz[-1] >= n - 2 else x0 + (nz[-1] + 2) * step
    return lo, hi


def knot_support(xs, sigma):
    """(lo, hi): the data values outside the open interval (lo, hi) have extinction exactly 0
    for the piecewise-linear extinction through the knots (xs, sigma), clamped beyond the ends;
    +-inf where the first or last knot's extinction is not 0; (inf, -inf) where all are 0.

    Worked numbers: knots 0, 1, 2, 3 with extinctions 0, 0, 2, 0 give (1, 3)."""
    sigma = np.asarray(sigma, np.float64)
    nz = np.flatnonzero(sigma > 0)
    if nz.size == 0:
        return math.inf, -math.inf
    lo = -math.inf if nz[0] == 0 else float(xs[nz[0] - 1])
    hi = math.inf if nz[-1] == len(sigma) - 1 else float(xs[nz[-1] + 1])
    return lo, hi


def zero_runs(xs, sigma):
    """The maximal intervals [lo, hi] of data values on which the piecewise-linear extinction
    through the knots (xs sorted, sigma), clamped beyond the ends, is exactly 0 (+-inf at the
    ends); a stretch of data that stays inside one of them is transparent.

    Worked numbers: knots 0, 1, 2, 3 with extinctions 0, 0, 2, 0 give [(-inf, 1), (3, inf)];
    0, 1, 2 with 1, 0, 1 give [(1, 1)].

    >>> zero_runs([0, 1, 2, 3], [0, 0, 2, 0])
    [(-inf, 1.0), (3.0, inf)]
    """
    xs, sigma = [float(x) for x in xs], [float(v) for v in sigma]
    runs = []
    for i, (x, v) in enumerate(zip(xs, sigma)):
        if v != 0.0:
            continue
        lo = -math.inf if i == 0 else x
        hi = math.inf if i == len(xs) - 1 else x
        if i > 0 and sigma[i - 1] == 0.0:
            runs[-1] = (runs[-1][0], hi)
        else:
            runs.append((lo, hi))
    return runs


# -- parsers ------------------------------------------------------------------------------------
def parse_inline(text: str) -> TransferFunction:
    """Parse ``"x r g b a; x r g b a; ..."`` (colour linear RGB in [0, 1], a = extinction).

    >>> parse_inline("0 1 1 1 0.5").max_sigma
    0.5
    """
    rows = [r for r in (s.strip() for s in text.replace("\n", ";").split(";")) if r]
    if not rows:
        raise TransferFunctionError("transfer function: empty string; expected 'x r g b a; ...'")
    pts = []
    for i, row in enumerate(rows):
        fields = row.replace(",", " ").split()
        if len(fields) != 5:
            raise TransferFunctionError(
                f"transfer function: control point {i + 1} ('{row}') has {len(fields)} values; "
                "each point needs 5: x r g b a")
        try:
            pts.append([float(f) for f in fields])
        except ValueError:
            raise TransferFunctionError(
                f"transfer function: control point {i + 1} ('{row}') is not numeric") from None
    p = np.array(pts, dtype=np.float64)
    return TransferFunction(p[:, 0], p[:, 1:4], p[:, 0].copy(), p[:, 4])


def from_dict(doc, *, opacity_unit_distance: float = 1.0, source: str = "JSON") -> TransferFunction:
    """Our JSON format or a ParaView preset (a dict, or a one-element list as ParaView exports)."""
    if isinstance(doc, list):
        if len(doc) != 1 or not isinstance(doc[0], dict):
            raise TransferFunctionError(
                f"transfer function {source}: a list must hold exactly one ParaView preset object")
        doc = doc[0]
    if not isinstance(doc, dict):
        raise TransferFunctionError(f"transfer function {source}: expected a JSON object")
    if "RGBPoints" in doc:
        return _from_paraview(doc, opacity_unit_distance, source)
    if "points" in doc:
        p = _array(doc["points"], 5, "points", source)
        return TransferFunction(p[:, 0], _colour(p[:, 1:4], doc, source), p[:, 0].copy(), p[:, 4])
    if "color" in doc and "extinction" in doc:
        c = _array(doc["color"], 4, "color", source)
        e = _array(doc["extinction"], 2, "extinction", source)
        return TransferFunction(c[:, 0], _colour(c[:, 1:4], doc, source), e[:, 0], e[:, 1])
    raise TransferFunctionError(
        f"transfer function {source}: expected 'points' ([[x, r, g, b, sigma], ...]), or 'color' "
        "([[x, r, g, b], ...]) with 'extinction' ([[x, sigma], ...]), or a ParaView preset with "
        "'RGBPoints'")


def to_dict(tf: TransferFunction, comment: str = "") -> dict:
    """A transfer function as our JSON format (linear colour), which :func:`from_dict` reads back
    exactly."""
    doc = {"format": "dvr-mi/transfer-function", "comment": comment, "color_space": "linear",
           "color": [[float(x), *map(float, c)] for x, c in zip(tf.color_x, tf.color_rgb)],
           "extinction": [[float(x), float(s)] for x, s in zip(tf.sigma_x, tf.sigma)]}
    return doc if comment else {k: v for k, v in doc.items() if k != "comment"}


def _array(value, width, key, source):
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TransferFunctionError(
            f"transfer function {source}: '{key}' must be a list of numeric rows of {width}") from None
    if a.ndim == 1 and len(a) % width == 0 and len(a) > 0:
        a = a.reshape(-1, width)   # flat list, as ParaView writes
    if a.ndim != 2 or a.shape[1] != width or len(a) == 0:
        raise TransferFunctionError(
            f"transfer function {source}: '{key}' must hold rows of {width} numbers, got shape "
            f"{list(a.shape)}")
    return a


def _colour(rgb, doc, source):
    space = doc.get("color_space", "linear")
    if space == "linear":
        return rgb
    if space == "srgb":
        return _srgb_to_linear(rgb)
    raise TransferFunctionError(
        f"transfer function {source}: 'color_space' is '{space}'; allowed: 'linear', 'srgb'")


def _srgb_to_linear(rgb):
    """sRGB's decoding (IEC 61966-2-1, as ``colour.models.eotf_sRGB``; written out here, since
    importing colour-science costs seconds in every process that loads a preset).

    >>> _srgb_to_linear(np.array([0.0, 0.04045, 0.5, 1.0])).round(6).tolist()
    [0.0, 0.003131, 0.214041, 1.0]
    """
    v = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    return np.clip(np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4), 0.0, 1.0)


def linear_to_srgb(rgb):
    """sRGB's encoding, the inverse of :func:`_srgb_to_linear`.

    >>> linear_to_srgb(np.array([0.0, 0.003131, 0.214041, 1.0])).round(4).tolist()
    [0.0, 0.0405, 0.5, 1.0]
    """
    v = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)


def to_paraview(tf: TransferFunction, name: str = "dvr-mi", unit: float = 1.0) -> list:
    """A transfer function as a ParaView preset (a one-element list, as ParaView exports):
    ``RGBPoints`` in sRGB, opacity ``Points`` per ``unit`` distance at the extinction's points
    (a = 1 - exp(-sigma unit), midpoint 0.5, sharpness 0), marked as linear in extinction
    between them (:data:`BETWEEN_POINTS`): :func:`from_dict` reads back ``tf`` (to float64
    round-off); ParaView, which interpolates opacity, shows the same points.

    >>> doc = to_paraview(parse_inline("0 0 0 0 0; 1 1 1 1 2"))
    >>> [round(v, 6) for v in doc[0]["RGBPoints"]], [round(v, 4) for v in doc[0]["Points"]]
    ([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.5, 0.0, 1.0, 0.8647, 0.5, 0.0])
    """
    srgb = linear_to_srgb(tf.color_rgb)
    alpha = -np.expm1(-np.asarray(tf.sigma, np.float64) * unit)
    return [{"Name": name, "Creator": "dvr-mi", "ColorSpace": "RGB", BETWEEN_POINTS: EXTINCTION,
             "RGBPoints": [float(v) for x, c in zip(tf.color_x, srgb) for v in (x, *c)],
             "Points": [float(v) for x, a in zip(tf.sigma_x, alpha) for v in (x, a, 0.5, 0.0)]}]


def _from_paraview(doc, unit, source):
    rgb_pts = _array(doc["RGBPoints"], 4, "RGBPoints", source)
    space = doc.get("ColorSpace", "RGB")
    x = rgb_pts[:, 0]
    srgb = rgb_pts[:, 1:4]
    if space in ("Lab", "CIELAB") and len(x) > 1:
        # ParaView interpolates these maps in CIE L*a*b*: resample densely, then decode.
        import colour
        fine = np.linspace(x[0], x[-1], 1024)
        lab = colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(srgb, 0, 1)))
        lab_f = np.stack([np.interp(fine, x, lab[:, c]) for c in range(3)], -1)
        linear = np.clip(colour.XYZ_to_RGB(colour.Lab_to_XYZ(lab_f), "sRGB", apply_cctf_encoding=False), 0, 1)
        x, rgb = fine, linear
    elif space in ("RGB", "Diverging", "HSV", "Step"):
        # Diverging/HSV are interpolated as RGB here (documented approximation).
        rgb = _srgb_to_linear(srgb)
    else:
        raise TransferFunctionError(
            f"transfer function {source}: ParaView ColorSpace '{space}' is not supported; "
            "supported: RGB, Lab, CIELAB, Diverging (as RGB), HSV (as RGB)")
    if "Points" in doc:
        op = _array(doc["Points"], 4, "Points", source)
        if np.any(op[:, 3] != 0):
            raise TransferFunctionError(
                f"transfer function {source}: opacity 'Points' with sharpness != 0 are not supported "
                "(each point is x, opacity, midpoint, sharpness; use sharpness 0)")
        if np.any((op[:, 1] < 0) | (op[:, 1] > 1)):
            raise TransferFunctionError(
                f"transfer function {source}: opacity values in 'Points' must lie in [0, 1]")
        ox, oa = _midpoint_resample(op)
        if doc.get(BETWEEN_POINTS, EXTINCTION) != EXTINCTION:
            raise TransferFunctionError(
                f"transfer function {source}: '{BETWEEN_POINTS}' may only be '{EXTINCTION}'")
        # VTK interpolates opacity, not extinction: convert on a dense grid so that the
        # piecewise-linear extinction follows -ln(1 - a(x)) between the control points.
        if len(ox) > 1 and BETWEEN_POINTS not in doc:
            ox = np.unique(np.concatenate([ox, np.linspace(ox[0], ox[-1], PARAVIEW_OPACITY_SAMPLES)]))
            oa = np.interp(ox, *_midpoint_resample(op))
    else:
        ox, oa = x[[0, -1]] if len(x) > 1 else x, np.ones(min(len(x), 2))
    if not (unit > 0 and math.isfinite(unit)):
        raise TransferFunctionError(
            f"transfer function {source}: opacity unit distance must be > 0, got {unit}")
    sigma = -np.log1p(-np.minimum(oa, MAX_OPACITY)) / unit
    return TransferFunction(x, rgb, ox, sigma)


def _midpoint_resample(op):
    """vtkPiecewiseFunction segments with a midpoint m (sharpness 0): linear from a0 to the mean
    at x0 + m (x1 - x0), then linear to a1. Returns explicit breakpoints."""
    xs, as_ = [op[0, 0]], [op[0, 1]]
    for (x0, a0, m, _), (x1, a1, _, _) in zip(op[:-1], op[1:]):
        if not 0 < m < 1:
            raise TransferFunctionError("transfer function: opacity midpoint must lie in (0, 1)")
        if m != 0.5:
            xs.append(x0 + m * (x1 - x0))
            as_.append(0.5 * (a0 + a1))
        xs.append(x1)
        as_.append(a1)
    return np.array(xs), np.array(as_)


def load_transfer_function(spec: str, *, opacity_unit_distance: float = 1.0,
                           resolve=None) -> TransferFunction:
    """A transfer function from a JSON file path (``*.json``) or an inline control-point string."""
    if not isinstance(spec, str) or not spec.strip():
        raise TransferFunctionError("transfer function: expected a .json path or 'x r g b a; ...'")
    text = spec.strip()
    if text.lower().endswith(".json"):
        path = resolve(text) if resolve else text
        if not os.path.isfile(path):
            raise TransferFunctionError(f"transfer function file '{text}' not found")
        try:
            with open(path, encoding="utf-8") as f:
                doc = json.load(f)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise TransferFunctionError(f"transfer function file '{text}' is not readable JSON: {e}") from None
        return from_dict(doc, opacity_unit_distance=opacity_unit_distance, source=f"file '{text}'")
    return parse_inline(text)
