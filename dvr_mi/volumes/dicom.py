"""DICOM volumes: a series of single-frame slices (a folder, or a list of files) or one
multi-frame file, read with pydicom (the DICOM toolkit of the Python world) and, for Siemens
mosaics and enhanced multi-frame files, nibabel's DICOM wrappers (which unpack mosaics from
Siemens' private CSA header and take each frame's position from the functional groups).

A series becomes one :class:`~dvr_mi.volumes.files.VolumeData` in RAS world axes (DICOM's patient
axes are LPS):

* slices are sorted by their position along the slice normal (the cross product of
  ``ImageOrientationPatient``'s two cosines), and the slice spacing is measured from those
  positions, not taken from ``SliceThickness`` (which is the slab's thickness, not the step);
  a step that varies by more than :data:`SPACING_TOLERANCE` is refused, as are two slices at
  one position;
* values are ``RescaleSlope * stored + RescaleIntercept``: Hounsfield units for CT (units
  ``"HU"``), ``DoseGridScaling`` times the stored value for RT dose (``"Gy"``);
* a folder holding more than one series (by ``SeriesInstanceUID``) is refused, with each
  series' UID, size and description listed; files in the folder that are not DICOM are skipped;
* slices are decoded one at a time into the float32 volume, so a series never needs two
  copies of itself in memory.

Compressed pixel data (JPEG, JPEG-LS, JPEG 2000, RLE) needs a pydicom decoder plugin
(``pylibjpeg``, ``pylibjpeg-openjpeg``, ``gdcm``); without one the error names the transfer
syntax and the plugin to install.
"""
from __future__ import annotations

import gzip
import io
import os
import warnings
from typing import NamedTuple

import numpy as np

from .volume import LPS, VolumeData, VolumeFileError, framed, in_frame

#: Largest relative deviation of one slice step from the median step that still counts as a
#: uniform spacing (scanners write positions to about 1e-5 mm; a missing slice is a 100 % step).
SPACING_TOLERANCE = 1e-2


def is_dicom(path: str) -> bool:
    """A DICOM file (the ``DICM`` marker at byte 128; ``.dcm`` / ``.dcm.gz`` by name) or a folder
    that is not a Zarr store."""
    if os.path.isdir(path):
        return True
    lower = path.lower()
    if lower.endswith((".dcm", ".dcm.gz", ".dicom", ".ima")):
        return True
    try:
        with open(path, "rb") as f:
            return f.read(132)[128:] == b"DICM"
    except OSError:
        return False


def load_dicom(source, series=None) -> VolumeData:
    """The volume of a DICOM folder, file, or list of slice files (see the module docstring);
    ``series``: the ``SeriesInstanceUID`` to read where they hold several."""
    name, slices = _series(source, series)
    first = slices[0].header
    if len(slices) == 1 and (int(getattr(first, "NumberOfFrames", 1) or 1) > 1 or _is_mosaic(first)):
        return _multiframe(slices[0].path, name)
    geometry = SliceSeries(slices, name)
    return geometry.volume(geometry.pixels())


def dicom_slices(source, series=None):
    """The :class:`SliceSeries` of a series of single-frame slices (its geometry from the
    headers, no pixel decoded), or None for a multi-frame file (read whole)."""
    name, slices = _series(source, series)
    first = slices[0].header
    if len(slices) == 1 and (int(getattr(first, "NumberOfFrames", 1) or 1) > 1 or _is_mosaic(first)):
        return None
    return SliceSeries(slices, name)


class Slice(NamedTuple):
    """One DICOM file of a series: its ``path`` and its ``header`` (pydicom's dataset, pixel
    data not read)."""
    path: str
    header: object


def _series(source, series):
    """(name, [:class:`Slice`]) of the one series to read, checked decodable."""
    name = source if isinstance(source, str) else f"{len(source)} DICOM files"
    files = _files(source, name)
    imageless = []
    headers = _headers(files, skip_others=isinstance(source, str) and os.path.isdir(source), name=name,
                       imageless=imageless)
    if not headers and imageless:
        kinds = ", ".join(sorted(set(imageless)))
        raise VolumeFileError(f"volume file '{name}': its {len(imageless)} DICOM file(s) hold no image "
                              f"(modality {kinds}: reports, presentation states or the like); a volume needs "
                              "image slices")
    if not headers:
        raise VolumeFileError(f"volume file '{name}': no DICOM files in it")
    found, chosen = {}, series
    for f, ds in headers:
        found.setdefault(str(getattr(ds, "SeriesInstanceUID", "")), []).append(Slice(f, ds))
    if chosen is not None:
        if chosen not in found:
            raise VolumeFileError(f"volume file '{name}': no DICOM series {chosen} in it; it holds: {_listed(found)}")
        found = {chosen: found[chosen]}
    if len(found) > 1:
        raise VolumeFileError(f"volume file '{name}': holds {len(found)} DICOM series; choose one by its "
                              f"SeriesInstanceUID (tfmedium 'series', dvr-mi --series): {_listed(found)}")
    (_, slices), = found.items()
    _check_decodable(*slices[0])
    return name, slices


def _listed(found):
    """The series of a folder: UID, file count, modality and description of each."""
    return "; ".join(f"{uid or '(none)'}: {len(v)} file(s), {getattr(v[0].header, 'Modality', '?')} "
                     f"'{getattr(v[0].header, 'SeriesDescription', '')}'" for uid, v in found.items())


def _files(source, name):
    if isinstance(source, str):
        if os.path.isdir(source):
            return sorted(os.path.join(source, f) for f in os.listdir(source)
                          if not f.startswith(".") and os.path.isfile(os.path.join(source, f))
                          and f.upper() != "DICOMDIR")
        return [source]
    missing = [f for f in source if not os.path.isfile(f)]
    if missing:
        raise VolumeFileError(f"volume file '{missing[0]}' not found")
    return list(source)


def _read(path, **kw):
    import pydicom
    if path.lower().endswith(".gz"):
        with gzip.open(path) as f:
            return pydicom.dcmread(io.BytesIO(f.read()), **kw)
    return pydicom.dcmread(path, **kw)


def _headers(files, skip_others, name, imageless=None):
    """[(file, dataset without pixel data)] of the DICOM files among ``files`` that hold an
    image; the modality of each skipped DICOM file without one is appended to ``imageless``."""
    from pydicom.errors import InvalidDicomError
    out = []
    for f in files:
        try:
            ds = _read(f, stop_before_pixels=True)
        except (InvalidDicomError, EOFError, OSError) as e:
            if skip_others and isinstance(e, InvalidDicomError):
                continue
            raise VolumeFileError(f"volume file '{f}': not a readable DICOM file ({type(e).__name__}: "
                                  f"{str(e).splitlines()[0] if str(e) else 'truncated'})") from None
        if "PixelData" not in ds and "FloatPixelData" not in ds and not hasattr(ds, "Rows"):
            if skip_others:
                if imageless is not None:
                    imageless.append(str(getattr(ds, "Modality", "none")))
                continue
            raise VolumeFileError(f"volume file '{f}': a DICOM file without an image "
                                  f"({getattr(ds, 'Modality', 'no modality')})")
        out.append(Slice(f, ds))
    return out


def _check_decodable(f, ds):
    """Refuse compressed pixel data that no installed pydicom decoder reads, before any geometry."""
    from pydicom.pixels import get_decoder
    syntax = ds.file_meta.get("TransferSyntaxUID") if hasattr(ds, "file_meta") else None
    if syntax is None or not syntax.is_compressed:
        return
    try:
        available = get_decoder(syntax).is_available
    except NotImplementedError:
        available = False
    if not available:
        raise VolumeFileError(
            f"volume file '{f}': pixel data compressed as {syntax.name} ({syntax}), which no installed "
            "pydicom decoder reads (pip install pylibjpeg pylibjpeg-libjpeg pylibjpeg-openjpeg, or "
            "python-gdcm)")


def _is_mosaic(ds):
    return "MOSAIC" in [str(t).upper() for t in getattr(ds, "ImageType", [])]


def _vector(ds, key, n, f, default=None):
    value = getattr(ds, key, None)
    if value is None and default is not None:
        return np.asarray(default, np.float64)
    if value is None or len(value) != n:
        raise VolumeFileError(f"volume file '{f}': DICOM attribute {key} is missing or malformed "
                              f"(got {value!r}); a volume needs it")
    return np.asarray([float(v) for v in value], np.float64)


class SliceSeries:
    """Single-frame slices sorted along their normal, their spacing from their positions: the
    geometry from the headers (``header``, a :class:`~dvr_mi.volumes.files.VolumeHeader`), the
    pixels decoded on demand, all of them or a region's (:meth:`pixels`)."""

    def __init__(self, slices, name):
        self.name = name
        f0, ds0 = slices[0]
        single = len(slices) == 1      # one image without patient geometry lies at the origin, unrotated
        cosines = _vector(ds0, "ImageOrientationPatient", 6, f0, (1, 0, 0, 0, 1, 0) if single else None)
        row, col = cosines[:3], cosines[3:]
        normal = np.cross(row, col)
        shape = (int(ds0.Rows), int(ds0.Columns))
        for f, ds in slices[1:]:
            if (int(ds.Rows), int(ds.Columns)) != shape:
                raise VolumeFileError(f"volume file '{name}': slice '{f}' is {ds.Rows}x{ds.Columns}, the series' "
                                      f"first is {shape[0]}x{shape[1]}")
            if np.abs(_vector(ds, "ImageOrientationPatient", 6, f) - cosines).max() > 1e-4:
                raise VolumeFileError(f"volume file '{name}': slice '{f}' has another orientation than '{f0}'")
        positions = np.array([_vector(ds, "ImagePositionPatient", 3, f, (0, 0, 0) if single else None)
                              for f, ds in slices])
        order = np.argsort(positions @ normal, kind="stable")
        slices, positions = [slices[i] for i in order], positions[order]
        pixel = _vector(ds0, "PixelSpacing", 2, f0, (1, 1) if single else None)   # (between rows, columns)
        step = _slice_step(slices, positions, normal, name) if len(slices) > 1 else \
            normal * float(getattr(ds0, "SpacingBetweenSlices", None) or getattr(ds0, "SliceThickness", None) or 1.0)
        units = "HU" if str(getattr(ds0, "Modality", "")).upper() == "CT" else str(getattr(ds0, "RescaleType", ""))
        direction = np.stack([row, col, step / np.linalg.norm(step)], axis=1)
        self.files = [f for f, _ in slices]
        self.shape = shape
        self.frame = ((pixel[1], pixel[0], float(np.linalg.norm(step))), positions[0], direction, units)
        self.header = framed((shape[1], shape[0], len(slices)), *self.frame[:3], name, units, axes=LPS)

    def pixels(self, lo=(0, 0, 0), hi=None):
        """The voxels [lo, hi) (x, y, z) as a (Z, Y, X) float32 array: only the slices in
        [lo_z, hi_z) are decoded, one at a time."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi or self.header.resolution
        out = np.empty((z1 - z0, y1 - y0, x1 - x0), np.float32)
        for k, f in enumerate(self.files[z0:z1]):
            out[k] = _pixels(_read(f), f)[y0:y1, x0:x1]
        return out

    def volume(self, array) -> VolumeData:
        """The whole series' volume of its :meth:`pixels`."""
        spacing, origin, direction, units = self.frame
        return in_frame(array, spacing, origin, direction, self.name, units, axes=LPS)


def _slice_step(slices, positions, normal, name):
    """The step vector between sorted slices (a tilted gantry: not along the normal; a sheared
    grid), refusing two slices at one position and uneven spacing."""
    steps = np.diff(positions @ normal)
    median = float(np.median(steps))
    if median <= 1e-6 or steps.min() <= 1e-3 * median:
        k = int(np.argmin(steps))
        raise VolumeFileError(f"volume file '{name}': slices '{slices[k].path}' and '{slices[k + 1].path}' lie at "
                              "the same position (several acquisitions, echoes or time points in one "
                              "series?); give one of them")
    bad = np.abs(steps - median) > SPACING_TOLERANCE * median
    if bad.any():
        k = int(np.argmax(np.abs(steps - median)))
        raise VolumeFileError(
            f"volume file '{name}': slice spacing is not uniform: {steps.min():.4g} to {steps.max():.4g} mm "
            f"(median {median:.4g} mm; {int(bad.sum())} step(s) off, the largest between '{slices[k].path}' and "
            f"'{slices[k + 1].path}'); a slice may be missing. Resample the series to one spacing first")
    return (positions[-1] - positions[0]) / (len(slices) - 1)


def _pixels(ds, f):
    """One frame's (or a multi-frame file's) values after the modality rescale, float32."""
    if int(getattr(ds, "SamplesPerPixel", 1) or 1) != 1:
        raise VolumeFileError(f"volume file '{f}': a colour ({ds.PhotometricInterpretation}) DICOM image; a "
                              "volume needs one value per voxel")
    try:
        stored = ds.pixel_array
    except Exception as e:              # noqa: BLE001 (pydicom raises several kinds for this)
        raise VolumeFileError(f"volume file '{f}': pixel data could not be read ({type(e).__name__}: "
                              f"{str(e).splitlines()[0]})") from None
    slope = float(getattr(ds, "RescaleSlope", 1.0) or 1.0)
    intercept = float(getattr(ds, "RescaleIntercept", 0.0) or 0.0)
    values = stored.astype(np.float32)
    if slope != 1.0 or intercept != 0.0:
        values = values * np.float32(slope) + np.float32(intercept)
    return values


def _multiframe(f, name):
    """One file holding a volume: RT dose (frames at ``GridFrameOffsetVector``), else a Siemens
    mosaic or an enhanced multi-frame image through nibabel's wrappers."""
    ds = _read(f)
    if "GridFrameOffsetVector" in ds:
        cosines = _vector(ds, "ImageOrientationPatient", 6, f)
        row, col = cosines[:3], cosines[3:]
        offsets = np.asarray([float(v) for v in ds.GridFrameOffsetVector], np.float64)
        steps = np.diff(offsets)
        if len(offsets) < 2 or np.ptp(steps) > SPACING_TOLERANCE * abs(np.median(steps)) or steps[0] == 0:
            raise VolumeFileError(f"volume file '{f}': RT dose frame offsets are not uniform: {offsets.tolist()}")
        pixel = _vector(ds, "PixelSpacing", 2, f)
        normal = np.cross(row, col) * np.sign(steps[0])
        origin = _vector(ds, "ImagePositionPatient", 3, f) + offsets[0] * np.cross(row, col)
        values = _pixels(ds, f) * np.float32(float(getattr(ds, "DoseGridScaling", 1.0)))
        units = str(getattr(ds, "DoseUnits", "")).replace("GY", "Gy")
        return in_frame(values, (pixel[1], pixel[0], abs(float(np.median(steps)))), origin,
                        np.stack([row, col, normal], axis=1), name, units, axes=LPS)
    with warnings.catch_warnings():     # nibabel.nicom warns that it is young on import
        warnings.simplefilter("ignore")
        from nibabel.nicom import dicomwrappers
    try:
        wrapper = dicomwrappers.wrapper_from_data(ds)
        data, affine = np.asarray(wrapper.get_data()), np.asarray(wrapper.affine, np.float64)
    except Exception as e:              # noqa: BLE001 (nibabel raises several kinds)
        kind = "Siemens mosaic" if _is_mosaic(ds) else "multi-frame image"
        raise VolumeFileError(f"volume file '{f}': the {kind} could not be unpacked (nibabel: "
                              f"{type(e).__name__}: {str(e).splitlines()[0]})") from None
    if data.ndim != 3:
        raise VolumeFileError(f"volume file '{f}': holds a {data.ndim}-D image of shape {list(data.shape)}; "
                              "a volume is 3-D (one time point, one b-value)")
    lin = affine[:3, :3]
    units = "HU" if str(getattr(ds, "Modality", "")).upper() == "CT" else ""
    return in_frame(np.transpose(data, (2, 1, 0)).astype(np.float32), np.linalg.norm(lin, axis=0),
                    affine[:3, 3], lin, name, units, axes=LPS)
