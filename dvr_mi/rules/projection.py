"""Projections of the data along a ray, ``dvr``'s blend modes besides ``composite`` (VTK's
meanings): ``maximum`` (maximum-intensity projection), ``minimum`` and ``average`` (the data's
mean over the ray's length inside the volume). A rule accumulates a ray's segments into a
:class:`Projection` (``riemann``: its samples, as every peer does; ``split``: each trilinear
cell's cubic, exactly, :meth:`dvr_mi.rules.split.volume.SplitVolume.project`); the pixel is the
transfer function's colour of the projected value, the background where the ray meets no data.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from ..core.params import finite_numbers

#: The ``blend`` modes of ``dvr``: the emission-absorption integral, the projections, the
#: isosurface (the first crossing of an iso value, :class:`IsoHit`), the integral of extinction.
BLENDS = ("composite", "maximum", "minimum", "average", "isosurface", "additive")

#: The blend modes that read the data of one ``tfmedium`` with a projecting rule.
DATA_BLENDS = ("maximum", "minimum", "average", "isosurface")

#: The rules that project: sampled, or exact.
PROJECTING_RULES = ("riemann", "split")

#: What a brick's render of a projection (``dvr`` with ``brick_aovs``) adds to its AOVs T and
#: t_entry: the state of its part of each ray, which the bricks' parts reduce to the whole ray's
#: (:func:`dvr_mi.distributed.blends.combine`). The isosurface's parts composite 'over' as the
#: composite's do (a hit is opaque), so it adds nothing.
BRICK_FIELDS = {"composite": (), "isosurface": (), "additive": ("tau",),
                **{b: ("vmax", "vmin", "total", "length") for b in ("maximum", "minimum", "average")}}


@dataclass
class Projection:
    """What a ray has seen of the data so far (Dr.Jit loop state, float64): its largest and
    smallest value, the integral of the data along the ray and the length that covers, and where
    along the ray (t) the extremes are (what an adjoint pass differentiates).

    Worked numbers: samples 1 and 3, each over 0.5 of the ray: vmax 3, vmin 1, total 2,
    length 1, so the average is 2."""
    vmax: mi.Float64
    vmin: mi.Float64
    total: mi.Float64
    length: mi.Float64
    tmax: mi.Float64
    tmin: mi.Float64

    @staticmethod
    def start() -> "Projection":
        return Projection(mi.Float64(-dr.inf), mi.Float64(dr.inf), mi.Float64(0.0), mi.Float64(0.0),
                          mi.Float64(0.0), mi.Float64(0.0))

    def seen(self, lo, hi, integral, length, active, at) -> "Projection":
        """This and a stretch of the ray (where ``active``) whose data lie in [lo, hi], reached
        at ``at`` = (t of lo, t of hi), with ``integral`` the data's integral over its ``length``
        (the first extreme of equal ones kept)."""
        more, less = active & (hi > self.vmax), active & (lo < self.vmin)
        return Projection(dr.select(more, hi, self.vmax), dr.select(less, lo, self.vmin),
                          dr.select(active, self.total + integral, self.total),
                          dr.select(active, self.length + length, self.length),
                          dr.select(more, at[1], self.tmax), dr.select(less, at[0], self.tmin))

    def fields(self) -> tuple:
        return self.vmax, self.vmin, self.total, self.length, self.tmax, self.tmin

    def extreme_at(self, blend):
        """t along the ray of the ``maximum``'s or ``minimum``'s value."""
        return self.tmax if blend == "maximum" else self.tmin

    def brick_fields(self) -> list:
        """:data:`BRICK_FIELDS` of this part of a ray (float32; the extremes 0 where it met no
        data, which its length 0 tells)."""
        hit = self.hit()
        return [mi.Float(dr.select(hit, self.vmax, 0.0)), mi.Float(dr.select(hit, self.vmin, 0.0)),
                mi.Float(self.total), mi.Float(self.length)]

    def value(self, blend):
        """The projected value of ``blend`` (``maximum``, ``minimum``, ``average``), float32."""
        if blend == "maximum":
            return mi.Float(self.vmax)
        if blend == "minimum":
            return mi.Float(self.vmin)
        return mi.Float(self.total / dr.select(self.length > 0.0, self.length, 1.0))

    def hit(self):
        """Lanes whose ray met data (a stretch of positive length)."""
        return self.length > 0.0

    def done(self):
        """Lanes whose answer is final (none: any sample may be the extreme)."""
        return mi.Bool(False)


@dataclass
class IsoHit:
    """Where a ray first crosses one of the iso values (Dr.Jit loop state): ``t`` (float64,
    inf: not yet) and the value it crosses.

    Worked numbers: iso 0.5 between samples 0.2 at t = 1 and 0.8 at t = 2: t = 1.5."""
    t: mi.Float64
    value: mi.Float64

    @staticmethod
    def start() -> "IsoHit":
        return IsoHit(mi.Float64(dr.inf), mi.Float64(0.0))

    def first(self, t, value, active) -> "IsoHit":
        """This or a crossing at t of ``value`` (where ``active``), whichever comes first."""
        nearer = active & (t < self.t)
        return IsoHit(dr.select(nearer, t, self.t), dr.select(nearer, value, self.value))

    def fields(self) -> tuple:
        return self.t, self.value

    def hit(self):
        return dr.isfinite(self.t)

    def done(self):
        """Lanes whose answer is final: the first crossing is found."""
        return self.hit()


@dataclass
class Jumper:
    """A projection's skipping along one segment (Dr.Jit loop state): the segment's ray in the
    macrocell grid's unit cube, and the ray parameter of the next macrocell lookup."""
    unit_ray: object
    t_check: mi.Float


#: The blend modes whose march skips macrocells: the isosurface (a cell whose range holds no iso
#: value). Two accelerations of a maximum were measured slower than none on the CT head and left
#: out (docs/speed.md): skipping the cells that cannot beat the ray's maximum so far, and ending
#: the march where the pixel is final (its rays reach their maximum late).
SKIPPING_BLENDS = ("isosurface",)


class ProjectionSkipping:
    """What an isosurface's march leaves out: a macrocell whose data range (``grid``, a
    :class:`dvr_mi.space.skipping.RangeGrid`) holds none of the ``isos`` adds nothing to the ray,
    and the march goes on from its last sample before the cell's exit. The sample where the cell
    is looked up is taken, and so is that last one, so the crossings between two samples are those
    of a march without skipping (two samples in one such cell lie on one side of every iso value):
    the image is the same, bit for bit.

    Worked numbers: iso 0.5 and a cell whose values lie in [0.1, 0.3] (widened by float32's
    interpolation round-off): of the 8 samples a ray takes through the cell at half a voxel, 2."""

    def __init__(self, grid, isos):
        self.grid, self.isos = grid, list(isos)

    def start(self, ray) -> Jumper:
        return Jumper(self.grid.unit_ray(ray), mi.Float(-dr.inf))

    def adds_nothing(self, lo, hi):
        """Lanes where a cell of data range [lo, hi] holds none of the iso values."""
        none = mi.Bool(True)
        for iso in self.isos:
            none &= (iso < lo) | (iso > hi)
        return none

    @dr.syntax
    def next_step(self, rule, seg, step, jumper: Jumper, active):
        """(the index of the step after ``step``, the jumper): the next one, or, where the
        macrocell at the step's sample adds nothing (:meth:`adds_nothing`), the last one before
        the cell's exit; the cell is looked up where a sample lies past the last lookup's exit."""
        k_next = step.k + 1
        t_check = jumper.t_check
        if active & (step.t >= t_check):
            inside, lo, hi, t_exit = self.grid.range_exit(jumper.unit_ray, step.t, active)
            useless = inside & self.adds_nothing(lo, hi)
            last = rule.index_past(seg, t_exit - 1e-3 * seg.dx) - 1.0
            k_next = dr.select(useless, dr.maximum(k_next, mi.UInt32(dr.clip(last, 0.0, 4294967040.0))), k_next)
            t_check = dr.select(inside, t_exit, t_check)
        return k_next, Jumper(jumper.unit_ray, t_check)


def parse_window(text) -> tuple:
    """The (lo, hi) of ``window``: "lo hi", lo < hi, what maps to black and to white.

    Worked example: ``parse_window("0 2")`` is (0.0, 2.0); a value 0.5 is grey 0.25."""
    values = finite_numbers(text) or []
    if len(values) != 2 or not values[0] < values[1]:
        raise ValueError(f"parameter 'window': 'lo hi', two finite numbers with lo < hi (what maps to black and "
                         f"to white), got '{text}'")
    return values[0], values[1]


def grey(value, window):
    """The grey of ``value`` through the ``window`` (lo, hi), clamped to [0, 1]."""
    lo, hi = window
    return dr.clip((value - lo) * (1.0 / (hi - lo)), 0.0, 1.0)


def parse_iso_values(text) -> list:
    """The iso values of ``iso_values``: "v1 v2 ..." (data units).

    Worked example: ``parse_iso_values("0.5, 1")`` is [0.5, 1.0]."""
    values = finite_numbers(text)
    if not values:
        raise ValueError(f"parameter 'iso_values': one or more finite data values ('v1 v2 ...'), got '{text}'")
    return values


def iso_values_outside(values, data_range):
    """The complaint about the iso ``values`` outside ``data_range`` (lo, hi), where no isosurface
    can be, or None where every one lies inside.

    >>> iso_values_outside([0.5, 7.0], (0.0, 1.0))
    "dvr: parameter 'iso_values': 7 outside the data's range [0, 1]: no isosurface there"
    """
    lo, hi = data_range
    outside = [v for v in values if not lo <= v <= hi]
    if not outside:
        return None
    return (f"dvr: parameter 'iso_values': {', '.join(f'{v:g}' for v in outside)} outside the data's range "
            f"[{lo:g}, {hi:g}]: no isosurface there")
