"""The volume type: a float32 array in Mitsuba's (Z, Y, X) layout, the box it fills in its own
frame and the file's placement of that box in the world (:class:`VolumeData`; a reader of
:mod:`dvr_mi.volumes.files` returns one), and the placements a renderer uses."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class VolumeFileError(ValueError):
    """A volume file is missing, of an unknown type or corrupt (the message says which)."""


@dataclass(frozen=True)
class VolumeHeader:
    """What a volume file says about its voxels without them: resolution, box, placement, units."""
    resolution: tuple[int, int, int]           # (X, Y, Z)
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    source: str = ""
    frame: np.ndarray | None = None            # 4x4 float64: box coordinates -> world; None: identity
    placed: bool = False                       # the file gives a position (a frame or a box)
    units: str = ""                            # of the values: "HU", "Gy", "" (unknown)

    @property
    def voxel_size(self):
        """(dx, dy, dz) size of one voxel, in the file's length unit."""
        return tuple((hi - lo) / n for lo, hi, n in zip(self.bbox_min, self.bbox_max, self.resolution))

    @property
    def direction(self):
        """3x3 float64: the world directions (columns) of the x, y and z index axes."""
        lin = np.eye(3) if self.frame is None else np.asarray(self.frame, np.float64)[:3, :3]
        return lin / np.linalg.norm(lin, axis=0)

    @property
    def origin(self):
        """World position of the first voxel's centre under the file's placement."""
        first = np.asarray(self.bbox_min, np.float64) + 0.5 * np.asarray(self.voxel_size)
        return tuple(float(v) for v in _apply(self.frame, first))

    def world_corners(self, mode="file"):
        """(8, 3) float64: the box's corners in world space under :func:`placement` ``mode``."""
        lo, hi = np.asarray(self.bbox_min, np.float64), np.asarray(self.bbox_max, np.float64)
        corners = np.array([[hi[i] if c >> i & 1 else lo[i] for i in range(3)] for c in range(8)])
        return _apply(placement(self, mode), corners)


@dataclass(frozen=True)
class VolumeData(VolumeHeader):
    array: np.ndarray | None = None            # (Z, Y, X) float32

    @property
    def header(self) -> VolumeHeader:
        return VolumeHeader(self.resolution, self.bbox_min, self.bbox_max, self.source, self.frame,
                            self.placed, self.units)


def boxed(array, bbox_min, bbox_max, source="", **frame) -> VolumeData:
    """A (Z, Y, X) float32 array filling the box [bbox_min, bbox_max] (``frame``: see :class:`VolumeHeader`)."""
    z, y, x = array.shape
    return VolumeData((x, y, z), tuple(bbox_min), tuple(bbox_max), source, array=array, **frame)


def centred(array, spacing=(1.0, 1.0, 1.0), source="") -> VolumeData:
    """A (Z, Y, X) array as a volume of the given (x, y, z) voxel spacing, centred on the origin."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim != 3 or min(array.shape) < 1:
        raise VolumeFileError(f"volume {source or ''}: expected a 3-D array, got shape {list(array.shape)}")
    return boxed(array, *centred_box(array.shape[::-1], spacing), source)


#: World axes (RAS) from a file's patient axes: LPS (DICOM, ITK) flips x and y.
LPS = (-1.0, -1.0, 1.0)


def in_frame(array, spacing, origin, direction, source="", units="", axes=(1.0, 1.0, 1.0)) -> VolumeData:
    """A (Z, Y, X) array placed as medical files place one: (x, y, z) ``spacing``, the world
    position ``origin`` of the first voxel's centre, and ``direction`` (3x3, its columns the
    directions of the x, y and z index axes), in patient axes that ``axes`` turns into RAS
    (:data:`LPS` for DICOM and ITK).

    >>> v = in_frame(np.zeros((2, 1, 1)), (1, 1, 3), (10, 20, 30), np.eye(3), axes=LPS)
    >>> v.origin, v.bbox_min, v.bbox_max                # first voxel at (-10, -20, 30) in RAS
    ((-10.0, -20.0, 30.0), (-0.5, -0.5, -3.0), (0.5, 0.5, 3.0))
    """
    vol = centred(array, tuple(float(s) for s in spacing), source)
    return VolumeData(**vars(framed(vol.resolution, spacing, origin, direction, source, units, axes)),
                      array=vol.array)


def framed(resolution, spacing, origin, direction, source="", units="", axes=(1.0, 1.0, 1.0)) -> VolumeHeader:
    """The :class:`VolumeHeader` of :func:`in_frame` for a grid of (X, Y, Z) ``resolution``."""
    spacing = np.asarray(spacing, np.float64)
    lin = np.asarray(direction, np.float64).reshape(3, 3)
    norms = np.linalg.norm(lin, axis=0)
    if not np.all(np.isfinite(lin)) or np.any(norms < 1e-6) or abs(np.linalg.det(lin / norms)) < 1e-3:
        raise VolumeFileError(f"volume file '{source}': its direction matrix {lin.tolist()} is singular")
    if not np.all(np.isfinite(origin)) or not np.all(np.isfinite(spacing)) or spacing.min() <= 0:
        raise VolumeFileError(f"volume file '{source}': spacing {spacing.tolist()} must be positive and the "
                              f"origin {list(origin)} finite")
    flip = np.diag(np.asarray(axes, np.float64))
    lin, o = flip @ (lin / norms), flip @ np.asarray(origin, np.float64)
    lo, hi = centred_box(resolution, spacing)
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = lin, o - lin @ (np.asarray(lo) + 0.5 * spacing)
    return VolumeHeader(tuple(int(n) for n in resolution), lo, hi, source, frame, True, units)


PLACEMENTS = ("file", "centred")


def placement(header: VolumeHeader, mode="file"):
    """4x4 float64 from a volume's box to world under ``mode`` (``"file"``: where the file puts
    it; ``"centred"``: the same orientation, the box's centre at the origin), or None for the
    identity.

    >>> v = in_frame(np.zeros((2, 1, 1)), (1, 1, 3), (10, 20, 30), np.eye(3))
    >>> placement(v, "centred") is None, placement(v)[:3, 3].tolist()
    (True, [10.0, 20.0, 31.5])
    """
    if mode == "centered":
        mode = "centred"
    if mode not in PLACEMENTS:
        raise ValueError(f"placement must be one of {', '.join(PLACEMENTS)}, got '{mode}'")
    frame = np.eye(4) if header.frame is None else np.array(header.frame, np.float64)
    if mode == "centred" and header.placed:
        centre = 0.5 * (np.asarray(header.bbox_min) + np.asarray(header.bbox_max))
        frame[:3, 3] -= _apply(frame, centre)
    return None if np.allclose(frame, np.eye(4), rtol=0, atol=1e-12) else frame


def _apply(frame, points):
    points = np.asarray(points, np.float64)
    return points if frame is None else points @ np.asarray(frame)[:3, :3].T + np.asarray(frame)[:3, 3]


def centred_box(resolution, spacing):
    """(bbox_min, bbox_max) of a grid of (x, y, z) ``resolution`` and ``spacing`` centred on the
    origin (the box :func:`centred` gives)."""
    half = [0.5 * n * s for n, s in zip(resolution, spacing)]
    return tuple(-float(h) for h in half), tuple(float(h) for h in half)
