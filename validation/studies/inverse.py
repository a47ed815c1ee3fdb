"""Study: the two inverse problems of :mod:`dvr_mi.validation.inverse_problems` converge.

Density (Marschner-Lobb, absorption only, from views of the known volume) and the CT head's
transfer function (from renderings with the true one), each optimised with ``mi.ad.Adam`` on
dvr's gradients from a constant start. Verdicts: the image loss falls to a tenth of its start or
less, and the parameter error (volume RMSE; transfer-function error) to half or less."""
from __future__ import annotations

from ..records import FULL, StudyResult
from ..inverse_problems import density, figure, transfer_function


def run(mode, progress=None, out_dir=None):
    res = StudyResult("inverse", "Inverse problems with dvr's gradients (Adam): density and transfer function")
    quick = mode != FULL
    rows = []
    for fn, start_key, final_key in ((density, "start_rmse", "final_rmse"),
                                     (transfer_function, "start_error", "final_error")):
        r = fn(quick)
        h = r["history"]
        first_loss, last_loss = h[0][2], h[-2][2]
        name = r["problem"]
        res.check(f"{name}: image loss, last / first iteration", last_loss / first_loss, 0.1)
        res.check(f"{name}: parameter error, final / start", r[final_key] / r[start_key], 0.5)
        rows.append([name, r.get("grid", "CT head"), r["views"], r["image"], r["iterations"], first_loss, last_loss,
                     r[start_key], r[final_key], r.get("final_psnr", float("nan")), r["seconds"]])
        res.data[name] = r
        if out_dir:
            res.figures.append(figure(r, out_dir, f"inverse_{name.replace(' ', '_')}.png"))
        if progress:
            progress(name)
    res.tables["inverse"] = (["problem", "grid", "views", "image", "iterations", "first loss", "last loss",
                              "start error", "final error", "final PSNR dB", "seconds"], rows)
    return res


def count(mode):
    return 2
