"""``dvr-mi info VOLUME``: a volume's shape, spacing, placement, units, values and histogram, as text."""
from __future__ import annotations

import numpy as np

from ..classification.presets import foreground, sample
from ..classification.transfer_function import TransferFunctionError
from .volume import VolumeData


def _row(values, digits=6):
    return ", ".join(f"{float(v):.{digits}g}" for v in values)


def histogram_lines(values, bins=24, width=40):
    """Text bars of a histogram: one line per bin, ``[lo, hi)  bar  share``.

    >>> print(histogram_lines(np.r_[np.zeros(3), np.ones(1)], bins=2, width=6))
                0 ..          0.5  ######  75.0 %
              0.5 ..            1  ##      25.0 %
    """
    counts, edges = np.histogram(values, bins=bins)
    top = max(int(counts.max()), 1)
    share = counts / max(int(counts.sum()), 1)
    return "\n".join(f"{edges[i]:13.6g} .. {edges[i + 1]:12.6g}  {'#' * int(round(width * counts[i] / top)):<{width}}"
                     f"  {100 * share[i]:4.1f} %" for i in range(len(counts)))


def describe(vol: VolumeData, bins=24) -> str:
    """The report ``dvr-mi info`` prints."""
    a = vol.array
    values = sample(a)
    corners = vol.world_corners()
    lines = [
        f"file        {vol.source}",
        f"voxels      {' x '.join(map(str, vol.resolution))} (x, y, z) = {a.size} voxels, float32 in memory "
        f"({a.nbytes / 2**20:.1f} MiB)",
        f"spacing     {_row(vol.voxel_size)} (file length unit; mm for medical files)",
        f"units       {vol.units or 'not stated by the file'}",
        f"placed      {'by the file' if vol.placed else 'not stated by the file: centred on the origin'}",
        f"origin      {_row(vol.origin)} (first voxel's centre, RAS world axes)",
    ]
    lines += [f"direction   {'x y z'.split()[i]}: {_row(d, 4)}" for i, d in enumerate(vol.direction.T)]
    lines += [f"world box   {_row(corners.min(axis=0))} .. {_row(corners.max(axis=0))}"]
    if values.size:
        p = np.percentile(values, [0.5, 50, 99.5])
        lines.append(f"values      min {values.min():.6g}, 0.5 % {p[0]:.6g}, median {p[1]:.6g}, 99.5 % {p[2]:.6g}, "
                     f"max {values.max():.6g}, mean {values.mean():.6g}")
        try:
            t, h = foreground(a)
            lines.append(f"foreground  {t:.6g} .. {h:.6g} (what --preset auto shows: Otsu's threshold to the 99.5 %)")
        except TransferFunctionError as e:
            lines.append(f"foreground  none: {e}")
        lines += [f"histogram   ({bins} bins{', of a sample' if values.size < a.size else ''})",
                  histogram_lines(values, bins)]
    else:
        lines.append("values      no finite values")
    return "\n".join(lines)
