"""What one sample's lookups cost: the trilinear fetch and the transfer-function table.

A benchmark, not a test: prints a table (and writes JSON with --json). Each variant is a minimal
Dr.Jit march along the throughput benchmark's rays (Marschner-Lobb --size^3, --res^2, half-voxel
steps) that does only the lookups named, timed in turn over --repeats rounds in one process
(min and median s, M samples/s):

* fetch: ``mi.Texture3f`` (the roofline probe) and Mitsuba's ``gridvolume.eval`` (what
  ``tfmedium`` uses);
* fetch + table: the 4-channel RGBA table as ``mi.Texture1f`` (what ``tfmedium`` uses), as two
  packet gathers of 4 floats, as two 64-bit gathers (sigma and a packed colour), nearest entry
  only (one gather of 4 floats: not exact between entries), no table at all (a piecewise-linear
  function of 4, 8 or 16 knots in arithmetic, :mod:`dvr_mi.classification.knots`), and the ``mi.Texture1f`` table with the fetch
  software-pipelined (the next sample's fetch issued before this sample's table);
* fewer fetches than samples: the 8 corner values of the cell the previous sample fell in kept
  in the loop state and gathered again only where the ray entered another cell, or, entering a
  neighbouring cell across one face, the 4 shared corners moved over and only the other 4
  gathered (the same values as the texture to rounding); fetch-only and with the table. The
  corner gathers per sample are printed too.

    python -m dvr_mi.validation.bench.lookups [--size 256] [--res 512] [--repeats 7] [--json out.json]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from .probes import probe_rays, volume_texture
from dvr_mi.classification.knots import KnotFunction
from ..records import write_json
from ..timing import machine_info, timed

TABLE = 4096


@dr.syntax
def march(kind, fetch, table, O, D, T0, N, DX):
    """Sum over the samples of a ray of what ``kind`` looks up (so nothing is optimised away),
    and the corner gathers of a fetch that reuses cells (0 for the others)."""
    acc = mi.Float(0.0)
    k = mi.UInt32(0)
    active = k < N
    state = fetch.start()
    s_next, state = fetch(dr.fma(D, T0, O), state, active)
    while dr.hint(active, label=f"lookup benchmark: {kind}"):
        if dr.hint(kind == "fetch + table, pipelined", mode="scalar"):
            s = s_next
            s_next, state = fetch(dr.fma(D, dr.fma(mi.Float(k + 1), DX, T0), O), state, active)
        else:
            s, state = fetch(dr.fma(D, dr.fma(mi.Float(k), DX, T0), O), state, active)
        acc += table(s, active)
        k += 1
        active &= k < N
    return acc, state[0]


class Stateless:
    """A fetch p -> value as the march's (value, state) interface (the state counts nothing)."""

    def __init__(self, fn):
        self.fn = fn

    @staticmethod
    def start():
        return (mi.UInt32(0),)

    def __call__(self, p, state, active):
        return self.fn(p, active), state


def _weights_product(c, w):
    out = mi.Float(0.0)
    for corner in range(8):
        weight = mi.Float(1.0)
        for i in range(3):
            weight *= w[i] if corner >> i & 1 else 1.0 - w[i]
        out = dr.fma(weight, c[corner], out)
    return out


class CellReuse:
    """Trilinear fetches along a ray that keep the 8 corner values of the last cell (state:
    gathers so far, cell (Vector3i), 8 corners). ``faces``: entering a neighbour across one face
    moves its 4 shared corners over and gathers only the other 4; otherwise any other cell
    gathers all 8."""

    def __init__(self, values, res, faces):
        self.values, self.res, self.faces = values, res, faces

    @staticmethod
    def start():
        return (mi.UInt32(0), mi.Vector3i(-7)) + tuple(mi.Float(0.0) for _ in range(8))

    def gather(self, cell, corner, active):
        idx = [mi.UInt32(dr.clip(cell[a] + (corner >> a & 1), 0, self.res - 1)) for a in range(3)]
        return dr.gather(mi.Float, self.values, dr.fma(dr.fma(idx[2], self.res, idx[1]), self.res, idx[0]), active)

    @dr.syntax
    def __call__(self, p, state, active):
        count, prev, *c = state
        x = dr.fma(p, 0.5, 0.5) * self.res - 0.5                  # the probe's cube [-1, 1]^3
        x0 = dr.floor(x)
        cell = mi.Vector3i(x0)
        d = cell - prev
        miss = active & dr.any(d != 0)
        if miss:
            c, n = self.refill(cell, d, c, miss)
            count += n
            prev = cell
        return _weights_product(c, x - x0), (count, prev, *c)

    def refill(self, cell, d, old, miss):
        """The corners of ``cell`` (lanes ``miss``) and the number of corners gathered."""
        one = (dr.abs(d[0]) + dr.abs(d[1]) + dr.abs(d[2])) == 1
        new, n = [], mi.UInt32(0)
        for corner in range(8):
            reuse, val = mi.Bool(False), mi.Float(0.0)
            if self.faces:
                for a in range(3):        # the corner across the face just crossed along axis a
                    ok = one & (d[a] == 1 - 2 * (corner >> a & 1))
                    val = dr.select(ok, old[corner ^ (1 << a)], val)
                    reuse |= ok
            fetch = miss & ~reuse
            new.append(dr.select(reuse, val, self.gather(cell, corner, fetch)))
            n += dr.select(fetch, 1, 0)
        return new, n


def lookups(size):
    """The variants: name -> (fetch(p, active) -> Float, table(s, active) -> Float)."""
    tex = volume_texture(size)
    grid = mi.load_dict({"type": "gridvolume", "data": tex.tensor(), "filter_type": "trilinear",
                         "wrap_mode": "clamp", "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)})
    rng = np.random.default_rng(0)
    rgba = rng.random((TABLE, 4)).astype(np.float32)
    lut = mi.Texture1f(mi.TensorXf(rgba), use_accel=False, filter_mode=dr.FilterMode.Linear,
                       wrap_mode=dr.WrapMode.Clamp)
    flat = mi.Float(rgba.ravel())
    bits = rgba.view(np.uint32)
    packed = (bits[:, 0].astype(np.uint64) << 32) | (np.uint64(0x3FF) & bits[:, 1].astype(np.uint64))
    words = mi.UInt64(packed)

    def texture_fetch(p, active):
        return tex.eval(mi.Point3f(dr.fma(p, 0.5, 0.5)), active)[0]

    def grid_fetch(p, active):
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        return grid.eval_1(it, active)

    def entry(s):
        x = dr.clip(s * (TABLE - 1), 0.0, TABLE - 1.001)
        i = mi.UInt32(x)
        return i, x - mi.Float(i)

    def none(s, active):
        return s

    def texture_table(s, active):
        v = lut.eval(mi.Point1f(s), active)
        return v[0] + v[1] + v[2] + v[3]

    def packet_table(s, active):
        i, f = entry(s)
        a, b = dr.gather(mi.Array4f, flat, i, active), dr.gather(mi.Array4f, flat, i + 1, active)
        v = dr.fma(f, b - a, a)
        return v[0] + v[1] + v[2] + v[3]

    def words_table(s, active):
        i, f = entry(s)
        out = mi.Float(0.0)
        for w in (dr.gather(mi.UInt64, words, i, active), dr.gather(mi.UInt64, words, i + 1, active)):
            sigma = dr.reinterpret_array(mi.Float, mi.UInt32(w >> 32))
            colour = mi.Float(mi.UInt32(w & 0x3FF))
            out = dr.fma(f, sigma + colour, out)
        return out

    # no table: a piecewise-linear RGBA function of K knots in arithmetic (what tfmedium does
    # for few control points, dvr_mi.classification.knots)
    def knot_function(K):
        xs = np.linspace(0.0, 1.0, K)
        f = KnotFunction(xs, mi.Float(rng.random(4 * K).astype(np.float32)), 4)

        def evaluate(s, active):
            v = f(s)
            return v[0] + v[1] + v[2] + v[3]
        return evaluate

    def nearest_table(s, active):
        i, _ = entry(s)
        v = dr.gather(mi.Array4f, flat, i, active)
        return v[0] + v[1] + v[2] + v[3]

    probe, grid_eval = Stateless(texture_fetch), Stateless(grid_fetch)
    corners = CellReuse(tex.tensor().array, size, faces=False)
    faces = CellReuse(tex.tensor().array, size, faces=True)
    return {
        "fetch: mi.Texture3f (the roofline probe)": (probe, none),
        "fetch: gridvolume.eval (tfmedium)": (grid_eval, none),
        "fetch: corners reused within a cell": (corners, none),
        "fetch: shared faces reused": (faces, none),
        "fetch, corners reused + table: mi.Texture1f": (corners, texture_table),
        "fetch + table: mi.Texture1f RGBA (tfmedium)": (probe, texture_table),
        "fetch + table: 2 packet gathers of 4 floats": (probe, packet_table),
        "fetch + table: 2 64-bit gathers": (probe, words_table),
        "fetch + table: nearest entry (inexact)": (probe, nearest_table),
        "fetch + 4 knots in arithmetic, no table": (probe, knot_function(4)),
        "fetch + 8 knots in arithmetic, no table": (probe, knot_function(8)),
        "fetch + 16 knots in arithmetic, no table": (probe, knot_function(16)),
        "fetch + table, pipelined": (probe, texture_table),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    mi.set_variant("llvm_ad_rgb")
    machine = machine_info()
    print(f"{machine['cpu']}, {machine['cpus']} CPUs, {machine['variant']}, LLVM {machine['llvm']}, {machine['date']}")
    rays, samples = probe_rays(args.size, args.res, 1.0 / args.size)
    variants = lookups(args.size)
    gathers, sums = {}, {}
    for name, (fetch, table) in variants.items():
        acc, count = march(name, fetch, table, *rays)             # compile
        dr.eval(acc, count)
        gathers[name] = float(dr.sum(mi.Float(count))[0]) / samples if isinstance(fetch, CellReuse) else 8.0
        sums[name] = np.array(acc, np.float64)
    times = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, (fetch, table) in variants.items():
            times[name].append(timed(lambda: march(name, fetch, table, *rays)[0], 1)[1][0])
    print(f"\nLookups per sample: Marschner-Lobb {args.size}^3, {args.res}^2 rays, {samples:.3g} samples, "
          f"{args.repeats} interleaved rounds")
    header = (f"{'variant':46s} {'min s':>7s} {'median s':>9s} {'M samples/s':>12s} {'vs probe':>9s} "
              f"{'gathers/sample':>15s} {'max rel diff':>13s}")
    print(header + "\n" + "-" * len(header))
    probe = min(next(iter(times.values())))
    rows = []
    for name, t in times.items():
        # the cell-reusing fetches against the texture they replace (the same table after them)
        ref = sums["fetch + table: mi.Texture1f RGBA (tfmedium)" if "table" in name else
                   "fetch: mi.Texture3f (the roofline probe)"]
        diff = float(np.max(np.abs(sums[name] - ref) / np.maximum(np.abs(ref), 1e-3))) if "reused" in name else None
        rows.append({"variant": name, "min_s": min(t), "median_s": float(np.median(t)),
                     "msamples_per_s": samples / min(t) / 1e6, "probe_over_variant": probe / min(t),
                     "gathers_per_sample": gathers[name], "max_rel_diff": diff})
        print(f"{name:46s} {min(t):7.3f} {np.median(t):9.3f} {samples / min(t) / 1e6:12.0f} {probe / min(t):9.2f} "
              f"{gathers[name]:15.2f} {'' if diff is None else f'{diff:.1e}':>13s}")
    if args.json:
        write_json(args.json, {"machine": machine, "samples": samples, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
