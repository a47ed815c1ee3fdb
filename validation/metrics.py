"""Image metrics of the studies: relative RMSE and errors, CIEDE2000, fitted convergence order."""
from __future__ import annotations

import numpy as np


def relative_rmse(img, ref):
    """RMSE over all pixels and channels divided by the mean of |ref| (linear radiance)."""
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean((img - ref) ** 2)) / max(np.mean(np.abs(ref)), 1e-300))


def relative_errors(img, ref, floor=1e-12):
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    return np.abs(img - ref) / np.maximum(np.abs(ref), floor)


def mean_ciede2000(img, ref):
    """Mean CIEDE2000 difference of two linear-RGB images seen as sRGB (colour-science)."""
    import colour

    def lab(x):
        x = np.clip(np.asarray(x, np.float64), 0.0, None)
        if x.shape[-1] == 1:
            x = np.repeat(x, 3, axis=-1)
        return colour.XYZ_to_Lab(colour.RGB_to_XYZ(x, "sRGB", apply_cctf_decoding=False))
    return float(np.mean(colour.difference.delta_E_CIE2000(lab(img), lab(ref))))


def fit_order(steps, errors):
    """Slope of log(error) against log(step): the convergence order."""
    x, y = np.log(np.asarray(steps, float)), np.log(np.asarray(errors, float))
    return float(np.polyfit(x, y, 1)[0])
