"""Inverse problems solved with dvr's gradients (``mi.ad.Adam``): recover an absorption-only
volume from views of it, or the CT head's transfer function from renderings with the true one
(:mod:`dvr_mi.validation.inverse_problems` holds both; the validator's inverse study runs them).

    python examples/inverse.py density|transfer_function [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import dvr_mi  # noqa: F401  (LLVM check, plugins)
import mitsuba as mi

from dvr_mi.validation.inverse_problems import density, figure, transfer_function


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", choices=["density", "transfer_function"])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="build/inverse")
    args = ap.parse_args(argv)
    mi.set_variant("llvm_ad_rgb")
    os.makedirs(args.out, exist_ok=True)
    fn = density if args.problem == "density" else transfer_function
    record = fn(args.quick, progress=lambda it, h: print(f"iteration {it:3d}  {h[1]:7.1f} s  loss {h[2]:.3e}  "
                                                         f"error {h[3]:.4g}", flush=True))
    figure(record, args.out, f"inverse_{args.problem}.png")
    with open(os.path.join(args.out, f"inverse_{args.problem}.json"), "w") as f:
        json.dump(record, f, indent=1)
    print(json.dumps({k: v for k, v in record.items() if k not in ("history", "truth", "recovered", "x")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
