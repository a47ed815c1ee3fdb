"""A volume as the ``split`` rule walks it: its grid in float64 (voxel coordinates, corners, box),
its extinction and colour as a piecewise-linear function of the data (:class:`KnotTable`), and
the walk itself, cell by cell (:meth:`SplitVolume.split`).

Two kinds of volume give one: a ``tfmedium`` (its transfer function's control points) and
Mitsuba's ``heterogeneous`` medium with a constant albedo (sigma_t = scale x grid: one linear
segment over the grid's range, so only the cells split the ray and the transmittance is exact).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import drjit as dr
import mitsuba as mi

from ...core.constants import KernelConstants, owned_floats, owned_words
from ...space.geometry import ray_box
from ...space.grids import cell_at, cell_base, corner_range, grid_frame, grid_ray, inverse_direction, next_plane, world_to_unit64
from ...space.cells import crossing, cubic, turning_points
from ...space.skipping import clear_cells
from ..compositing import to_channels
from .pieces import MAX_SPLIT_KNOTS, Cell, KnotTable, PieceWalk, StepSum, Stretch, integrate_cell, integrate_piece, real
from ...classification.transfer_function import zero_runs


def refuse_spectral():
    if mi.is_spectral:
        raise ValueError("dvr: quadrature 'split' needs an RGB or monochromatic variant (the spectral "
                         "colour model is not linear); use quadrature 'riemann' in spectral variants")


#: Cells the primal walk tests per iteration before it integrates the pieces found: a lane that
#: found its cell waits for the others' search, and a lane that found none goes on searching in
#: the next iteration (3: the fastest of 1, 2, 3 and 6 on the CT head frame).
SEARCH_CELLS = 3


class RaySpan(NamedTuple):
    """The stretch [lo, hi] of ``ray`` a split integrates; ``ends``: (lo is its segment's entry,
    hi its exit)."""
    ray: object
    lo: object
    hi: object
    ends: tuple


class SplitQuery(NamedTuple):
    """What a split stretch is asked for. ``allow``: per channel the error the stretch may make
    per unit of transmittance share (tolerance x max(L so far, 1e-3)), then the tolerance itself;
    None: the optical depth alone. ``replay``: an adjoint pass
    (:class:`dvr_mi.rules.compositing.Replay`), whose pieces propagate their own contributions;
    None: the primal. ``depth_left``: the walk stops after the cell where the stretch's optical
    depth reaches it (early ray termination; None: never). ``shading``: the shading at the
    quadrature nodes (:class:`dvr_mi.rules.split.pieces.NodeShading` of the ray; None: emission
    alone)."""
    allow: object = None
    replay: object = None
    depth_left: object = None
    shading: object = None


class SplitVolume:
    """What the ``split`` rule reads of one medium, built before tracing: ``values`` (the flat
    (Z, Y, X) data array, the medium's differentiable parameter), its resolution ``res``
    (X, Y, Z), its float64 world-to-unit matrix, its world ``box`` (empty outside it), the
    ``table`` of its extinction and colour in the data, and ``sigma`` (the extinction at the
    table's knots, host floats: a cell whose data stays where it is 0 is skipped, by one bit per
    cell, :func:`dvr_mi.space.skipping.clear_cells`; ``cached(key, build)``: where those bits are
    kept between renders, None: built for this one)."""

    def __init__(self, values, res, world_to_unit64, box, table, sigma, cached=None):
        self.values, self.res, self.table = values, tuple(int(r) for r in res), table
        self.frame = KernelConstants(grid_frame(world_to_unit64, self.res), mi.Float64)
        self.box = KernelConstants([*box.min, *box.max], mi.Float64)
        runs = zero_runs(table.host_xs, sigma)

        def build():
            return owned_words(clear_cells(np.array(dr.detach(values)).reshape(self.res[::-1]), runs))
        # the cells' transparency depends on the data and the runs only
        self.clear_bits = build() if cached is None else cached(("clear cells", tuple(runs)), build)
        c = KernelConstants([r + 1 for r in self.res], mi.UInt32)
        self.cells = [c[i] for i in range(3)]

    @staticmethod
    def of_tfmedium(m, cached=None) -> "SplitVolume":
        refuse_spectral()
        if len(m.tf_x) > MAX_SPLIT_KNOTS:
            raise ValueError(f"dvr: quadrature 'split' takes transfer functions of up to {MAX_SPLIT_KNOTS} "
                             f"control points, this tfmedium's has {len(m.tf_x)}; use 'preintegrated' or "
                             "'adaptive'")
        return SplitVolume(m.data_tensor().array, m.volume.resolution(), m.world_to_unit64(), m.bbox(),
                           KnotTable(m.tf_x, m.tf_values.array, m.scale_param), m.compiled.values[:, 3], cached)

    @staticmethod
    def of_heterogeneous(medium, volume, tensor, cached=None) -> "SplitVolume":
        """sigma_t = scale x grid, the albedo constant: one segment over the grid's value range
        (the data never leave it), colour the albedo."""
        refuse_spectral()
        params = mi.traverse(medium)
        name = medium.class_name()
        if tensor is None or tensor.shape[3] != 1 or "albedo.value.value" not in params.keys():
            raise ValueError(f"dvr: quadrature 'split' takes a '{name}' medium with a one-channel sigma_t grid "
                             "and a constant albedo (sigma_t linear in the grid: the cells split the ray); "
                             "use 'preintegrated' or 'adaptive'")
        albedo = np.broadcast_to(np.array(params["albedo.value.value"], np.float64).ravel(), (3,))
        data = np.array(dr.detach(tensor.array), np.float64)
        lo, hi = (float(data.min()), float(data.max())) if data.size else (0.0, 1.0)
        hi = hi if hi > lo else lo + 1.0
        values = np.array([[*albedo, lo], [*albedo, hi]])
        table = KnotTable([lo, hi], owned_floats(values), owned_floats([float(params["scale"])]))
        return SplitVolume(tensor.array, tensor.shape[2::-1], world_to_unit64(volume), volume.bbox(), table,
                           values[:, 3], cached)

    def cell_clear(self, base):
        """Whether the cells above the voxel coordinates ``base`` (:func:`dvr_mi.space.grids.cell_base`)
        have no extinction: one bit of :func:`dvr_mi.space.skipping.clear_cells`."""
        c = [mi.UInt32(dr.clip(base[i] + 1, 0, mi.Int32(self.cells[i] - 1))) for i in range(3)]
        i = dr.fma(dr.fma(c[2], self.cells[1], c[1]), self.cells[0], c[0])
        word = dr.gather(mi.UInt32, self.clear_bits, i >> 5)
        return ((word >> (i & 31)) & 1) != 0

    def box_ends(self, ray, lo, hi, ends):
        """[lo, hi] in float64, an end that is the volume box's face (``ends``: lo is the
        segment's entry, hi its exit) moved onto the face as float64 puts it: the float32 entry
        and exit are off by up to a rounding unit of t (6e-5 at t = 500), which, where the data
        at the face is seen, is an error of the same relative size."""
        o = [real(ray.o[i]) for i in range(3)]
        d = [real(ray.d[i]) for i in range(3)]
        b = self.box
        _, t0, t1 = ray_box(o, d, [b[0], b[1], b[2]], [b[3], b[4], b[5]])
        lo, hi = real(lo), real(hi)
        near = 4e-7 * dr.maximum(dr.abs(t0), dr.abs(t1))
        lo = dr.select(ends[0] & (dr.abs(lo - t0) <= near), t0, lo)
        hi = dr.select(ends[1] & (dr.abs(hi - t1) <= near), t1, hi)
        return lo, hi

    def split(self, span: RaySpan, query: SplitQuery, active, grid=None):
        """(tau, C, tangent) over the ``span`` [lo, hi] of its ray (its ends on the box's faces in
        float64: :meth:`box_ends`), in float64: cell by cell (between planes through voxel
        centres the data along the ray is the cubic of the cell's 8 corners), each split at its
        turning points and control points (:class:`dvr_mi.rules.split.pieces.PieceWalk`),
        composited front to back: the primal by :meth:`seen_cells`, an adjoint pass by
        :meth:`every_cell`, as the ``query`` asks (:class:`SplitQuery`); tangent: the
        forward-mode image tangent of the stretch in an adjoint pass (else 0). ``grid``: the
        medium's macrocells (:class:`dvr_mi.space.skipping.MacrocellGrid`; None: no skipping)."""
        ray, allow, replay = span.ray, query.allow, query.replay
        inv_allow = None if allow is None else [1.0 / real(v) for v in allow]
        t, t_end = self.box_ends(ray, span.lo, span.hi, span.ends)
        walk = CellWalk(self, ray, t, t_end, grid, query.shading)
        stop = real(dr.inf) if query.depth_left is None else real(query.depth_left)
        active = mi.Bool(active) & (t_end > t)
        if replay is None:
            acc = self.seen_cells(walk, t, inv_allow, active, stop)
        else:
            acc = self.every_cell(walk, t, inv_allow, active, stop, replay)
        # detached: a loop whose body propagated derivatives returns AD-enabled outputs
        # (Dr.Jit 1.5.0), which the march's own step contribution must not reach into
        C = to_channels(dr.detach(acc.C))
        return mi.Spectrum(mi.Float(dr.detach(acc.tau))), mi.Spectrum(*[mi.Float(c) for c in C]), \
            dr.detach(acc.tangent)

    @dr.syntax
    def project(self, span: RaySpan, acc, active):
        """``acc`` (:class:`dvr_mi.rules.projection.Projection`) and the data over the ``span``,
        exactly, cell by cell in float64: a cell's extremes at its stretch's ends or where its
        cubic turns (:func:`dvr_mi.space.cells.turning_points`), its integral that of the cubic,
        l (a0 + a1 / 2 + a2 / 3 + a3 / 4); its fields."""
        t, t_end = self.box_ends(span.ray, span.lo, span.hi, span.ends)
        walk = CellWalk(self, span.ray, t, t_end, None)
        active = mi.Bool(active) & (t_end > t)
        while dr.hint(active, label="dvr: split projection (cells)"):
            cell, end = walk.cell(t)
            a = cell.cubic()
            e0, e1 = turning_points(a, real(1.0))
            us = [real(0.0), real(1.0), e0, e1]
            u_lo, u_hi, lo, hi = us[0], us[0], cubic(a, us[0]), cubic(a, us[0])
            for u in us[1:]:
                v = cubic(a, u)
                u_lo, lo = dr.select(v < lo, u, u_lo), dr.minimum(lo, v)
                u_hi, hi = dr.select(v > hi, u, u_hi), dr.maximum(hi, v)
            mean = a[0] + a[1] / 2.0 + a[2] / 3.0 + a[3] / 4.0
            acc = acc.seen(lo, hi, mean * cell.l, cell.l, active, (dr.fma(u_lo, cell.l, t), dr.fma(u_hi, cell.l, t)))
            t = end
            active &= t < walk.t_end
        return acc.fields()

    @dr.syntax
    def find_iso(self, span: RaySpan, hit, isos, active, skip=None):
        """(t, value): ``hit`` (:class:`dvr_mi.rules.projection.IsoHit`) or the ``span``'s first
        crossing of one of the ``isos``, exactly: cell by cell in float64, the first root of the
        cell's cubic less the value on its monotone pieces (Marmitt et al. 2004; the root by
        :func:`dvr_mi.space.cells.crossing`); the walk ends at the cell that holds it. ``skip``
        (:class:`dvr_mi.rules.projection.ProjectionSkipping`, None: none): a macrocell whose data
        range holds no iso value is jumped over to just before its exit (looked up once t passes
        the last lookup's exit), where the cells take over."""
        t, t_end = self.box_ends(span.ray, span.lo, span.hi, span.ends)
        walk = CellWalk(self, span.ray, t, t_end, None if skip is None else skip.grid)
        t_hit, value = hit.fields()
        t_check = real(-dr.inf)
        active = mi.Bool(active) & (t_end > t) & ~dr.isfinite(t_hit)
        while dr.hint(active, label="dvr: split isosurface (cells)"):
            if dr.hint(skip is not None, mode="scalar"):
                look = active & (t >= t_check)
                if look:
                    inside, lo, hi, t_exit = walk.grid.range_exit(walk.unit_ray, mi.Float(t), look)
                    exit64 = real(t_exit)
                    useless = inside & skip.adds_nothing(lo, hi)
                    t = dr.select(useless, dr.minimum(dr.maximum(t, exit64 - walk.margin(exit64)), walk.t_end), t)
                    t_check = dr.select(inside, exit64, t_check)
            cell, end = walk.cell(t)
            a = cell.cubic()
            e0, e1 = turning_points(a, real(1.0))
            u_first, v_first = real(dr.inf), real(0.0)
            for iso in isos:
                iso = real(iso)
                u_iso = real(dr.inf)
                for lo, hi in ((e1, real(1.0)), (e0, e1), (real(0.0), e0)):   # the first piece last: it wins
                    f_lo, f_hi = cubic(a, lo) - iso, cubic(a, hi) - iso
                    brackets = (hi > lo) & (f_lo * f_hi <= 0.0) & ((f_lo != 0.0) | (f_hi != 0.0))
                    u_iso = dr.select(brackets, crossing(a, lo, hi, iso), u_iso)
                nearer = u_iso < u_first
                u_first, v_first = dr.select(nearer, u_iso, u_first), dr.select(nearer, iso, v_first)
            found = active & dr.isfinite(u_first)
            t_hit = dr.select(found, dr.fma(u_first, cell.l, t), t_hit)
            value = dr.select(found, v_first, value)
            t = end
            active &= (t < walk.t_end) & ~found
        return t_hit, value

    @dr.syntax
    def seen_cells(self, walk, t, inv_allow, active, stop) -> StepSum:
        """The primal walk from t, one piece per iteration: a lane whose cell is done takes the
        next cell that has extinction (:meth:`to_seen`, the transparent ones before it passed
        over), and every lane that holds a cell integrates its next piece
        (:class:`dvr_mi.rules.split.pieces.PieceWalk`), so that a lane does not wait for the pieces of
        the other lanes' cells (cells hold 1 to 10 pieces). The pieces, their order and their
        sums are those of :func:`dvr_mi.rules.split.pieces.integrate_cell`; the ray stops after the cell
        where its depth reaches ``stop``, as the adjoint's walk does."""
        table = self.table
        acc = StepSum.start()
        t_check = real(-dr.inf)
        held = mi.Bool(False)                         # the lane holds a cell with pieces left
        z = real(0.0)
        a, l, end, t_cell, reach = (z, z, z, z), z, z, z, (z, z)
        pieces = PieceWalk(z, z, z, z, z, z, mi.Bool(False), mi.UInt32(0))
        while dr.hint(active, label="dvr: split pieces along the ray"):
            need = active & ~held
            if need:
                t, t_check, found = self.to_seen(walk, t, t_check, need)
                cell, end = walk.cell(t)
                corners = cell.corners()
                a, l, t_cell, reach = cell.cubic(corners), cell.l, real(t), corner_range(corners)
                pieces = PieceWalk.start(table, a, reach)
                held |= found
            done = mi.Bool(False)
            if held:                                  # a lane without a cell adds nothing
                light = None if walk.shading is None else walk.shading.on(t_cell, l)
                ub, span, passes, x = pieces.piece(table, a, reach)
                acc = integrate_piece(Stretch(table, a, l, inv_allow, light), pieces.u, ub, acc, held, span)
                pieces = pieces.past(a, ub, passes, x)
                done = pieces.done(table)
            t = dr.select(done, end, t)
            held &= ~done
            active &= ~(done & (acc.tau >= stop)) & (held | (t < walk.t_end))
        return acc

    @dr.syntax
    def to_seen(self, walk, t, t_check, active):
        """(t, t_check, found): t moved on, cell by cell, to the first cell stretch whose corner
        range has extinction (the trilinear field stays within its corners' range, so a cell
        whose range has none adds nothing; ``found``), to the walk's end, or by
        :data:`SEARCH_CELLS` cells (not found: the search goes on in the next iteration); one
        bit per cell holds the test (:meth:`cell_clear`). With macrocells, the block around t is
        looked up once t passes ``t_check`` (the last block's exit): an empty block is jumped
        over to just before its exit, where the cell test takes over."""
        searching = mi.Bool(active) & (t < walk.t_end)
        tries = mi.UInt32(0)
        found = mi.Bool(False)
        while dr.hint(searching, label="dvr: split cells (to the next one seen)"):
            if dr.hint(walk.grid is not None, mode="scalar"):
                look = searching & (t >= t_check)
                if look:
                    empty, t_exit = walk.grid.empty_exit(walk.unit_ray, mi.Float(t), look)
                    exit64 = real(t_exit)
                    t = dr.select(empty, dr.minimum(dr.maximum(t, exit64 - walk.margin(exit64)), walk.t_end), t)
                    t_check = exit64
            end = walk.end(t)
            clear = self.cell_clear(cell_base(walk.g0, walk.gd, t, end)) | (t >= walk.t_end)
            found = searching & ~clear
            t = dr.select(searching & clear, end, t)
            tries += 1
            searching &= clear & (t < walk.t_end) & (tries < SEARCH_CELLS)
        return t, t_check, found

    @dr.syntax
    def every_cell(self, walk, t, inv_allow, active, stop, replay) -> StepSum:
        """The adjoint walk from t: every cell (a derivative can be non-zero where the extinction
        is 0), each replayed (:func:`dvr_mi.rules.split.pieces.replay_piece`); it stops where the primal
        stopped (transparent cells add exactly 0 to the optical depth)."""
        acc = StepSum.start()
        while dr.hint(active, label="dvr: split cells (adjoint)"):
            cell, end = walk.cell(t)
            with dr.suspend_grad():
                corners = cell.corners()
            acc = integrate_cell(Stretch(self.table, cell.cubic(corners), cell.l, inv_allow, None, replay, cell), acc,
                                 active, corner_range(corners))
            t = end
            active &= (t < walk.t_end) & (acc.tau < stop)
        return acc


class CellWalk:
    """A ray's walk over a :class:`SplitVolume`'s cells (read only inside the loops): the ray in
    voxel coordinates, g(t) = g0 + t gd, with 1 / gd (float64), the walk's end ``t_end``, the
    least stretch it takes (1e-9 of the walk: every iteration moves on), the macrocells
    (``grid``, None: no skipping) with the ray in their unit cube, and the ``shading`` at the
    quadrature nodes (:class:`dvr_mi.rules.split.pieces.NodeShading`; None: emission alone)."""

    def __init__(self, volume, ray, t, t_end, grid, shading=None):
        self.volume, self.ray, self.t_end, self.grid, self.shading = volume, ray, t_end, grid, shading
        self.g0, self.gd = grid_ray(volume.frame, ray)
        self.inv = inverse_direction(self.gd)
        self.floor = 1e-9 * (t_end - t)
        self.unit_ray = None if grid is None else grid.unit_ray(ray)
        # 1e-3 voxel in t
        self.voxel_t = 1e-3 / dr.maximum(dr.maximum(dr.abs(self.gd[0]), dr.abs(self.gd[1])), dr.abs(self.gd[2]))

    def margin(self, t_exit):
        """How far short of an empty block's exit a jump stops: 1e-3 voxel, and the float32
        rounding of the exit's t."""
        return self.voxel_t + 1e-6 * dr.abs(t_exit)

    def end(self, t):
        """The end of the cell stretch from t: the next plane through voxel centres (or the
        walk's end)."""
        return dr.clip(next_plane(self.g0, self.gd, t, self.inv), t + self.floor, self.t_end)

    def cell(self, t):
        """(the :class:`dvr_mi.rules.split.pieces.Cell` of the stretch from t to :meth:`end`, that
        stretch's end)."""
        end = self.end(t)
        index, p = cell_at(self.volume.res, self.g0, self.gd, t, end)
        return Cell(self.volume.values, index, p, [self.gd[i] * (end - t) for i in range(3)], end - t), end
