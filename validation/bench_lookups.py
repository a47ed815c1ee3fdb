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
  function of 8 segments in arithmetic), and the ``mi.Texture1f`` table with the fetch
  software-pipelined (the next sample's fetch issued before this sample's table).

    python validation/bench_lookups.py [--size 256] [--res 512] [--repeats 7] [--json out.json]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import drjit as dr
import mitsuba as mi

from dvr_mi.validation.bench_throughput import probe_rays, volume_texture
from dvr_mi.constants import KernelConstants
from dvr_mi.validation.common import machine_info, timed, write_json

TABLE = 4096


@dr.syntax
def march(kind, fetch, table, O, D, T0, N, DX):
    """Sum over the samples of a ray of what ``kind`` looks up (so nothing is optimised away)."""
    acc = mi.Float(0.0)
    k = mi.UInt32(0)
    active = k < N
    s_next = fetch(dr.fma(D, T0, O), active)
    while dr.hint(active, label=f"lookup benchmark: {kind}"):
        if dr.hint(kind == "fetch + table, pipelined", mode="scalar"):
            s = s_next
            s_next = fetch(dr.fma(D, dr.fma(mi.Float(k + 1), DX, T0), O), active)
        else:
            s = fetch(dr.fma(D, dr.fma(mi.Float(k), DX, T0), O), active)
        acc += table(s, active)
        k += 1
        active &= k < N
    return acc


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

    # no table: a piecewise-linear RGBA function of 8 segments evaluated in arithmetic
    K = 8
    xs = np.linspace(0.0, 1.0, K + 1)
    vals = rng.random((K + 1, 4))
    seg = KernelConstants([*xs[:-1], *(1.0 / np.diff(xs)), *(vals[1:] - vals[:-1]).ravel(), *vals[0]])
    x_i, inv_w = [seg[i] for i in range(K)], [seg[K + i] for i in range(K)]
    dv = [[seg[2 * K + 4 * i + j] for j in range(4)] for i in range(K)]
    v0 = [seg[6 * K + j] for j in range(4)]

    def piecewise_linear(s, active):
        out = list(v0)
        for i in range(K):
            t = dr.clip((s - x_i[i]) * inv_w[i], 0.0, 1.0)
            out = [dr.fma(t, dv[i][j], out[j]) for j in range(4)]
        return out[0] + out[1] + out[2] + out[3]

    def nearest_table(s, active):
        i, _ = entry(s)
        v = dr.gather(mi.Array4f, flat, i, active)
        return v[0] + v[1] + v[2] + v[3]

    return {
        "fetch: mi.Texture3f (the roofline probe)": (texture_fetch, none),
        "fetch: gridvolume.eval (tfmedium)": (grid_fetch, none),
        "fetch + table: mi.Texture1f RGBA (tfmedium)": (texture_fetch, texture_table),
        "fetch + table: 2 packet gathers of 4 floats": (texture_fetch, packet_table),
        "fetch + table: 2 64-bit gathers": (texture_fetch, words_table),
        "fetch + table: nearest entry (inexact)": (texture_fetch, nearest_table),
        "fetch + 8 linear segments, no table": (texture_fetch, piecewise_linear),
        "fetch + table, pipelined": (texture_fetch, texture_table),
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
    for name, (fetch, table) in variants.items():
        dr.eval(march(name, fetch, table, *rays))             # compile
    times = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, (fetch, table) in variants.items():
            times[name].append(timed(lambda: march(name, fetch, table, *rays), 1)[1][0])
    print(f"\nLookups per sample: Marschner-Lobb {args.size}^3, {args.res}^2 rays, {samples:.3g} samples, "
          f"{args.repeats} interleaved rounds")
    header = f"{'variant':46s} {'min s':>7s} {'median s':>9s} {'M samples/s':>12s} {'vs probe':>9s}"
    print(header + "\n" + "-" * len(header))
    probe = min(next(iter(times.values())))
    rows = []
    for name, t in times.items():
        rows.append({"variant": name, "min_s": min(t), "median_s": float(np.median(t)),
                     "msamples_per_s": samples / min(t) / 1e6, "probe_over_variant": probe / min(t)})
        print(f"{name:46s} {min(t):7.3f} {np.median(t):9.3f} {samples / min(t) / 1e6:12.0f} {probe / min(t):9.2f}")
    if args.json:
        write_json(args.json, {"machine": machine, "samples": samples, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
