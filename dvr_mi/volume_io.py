"""Scalar volumes from files, with their physical extent: ``.vol``, ``.npy``, NIfTI, InVesalius,
Zarr (an array, or an OME-Zarr multiscale image: ``image.zarr`` its full-resolution level,
``image.zarr/N`` the level stored as dataset ``N``).

:func:`load_volume` returns a :class:`VolumeData`: a float32 array in Mitsuba's (Z, Y, X) layout
(x fastest) and the world-space box it fills. Files without an explicit box (``.npy``, NIfTI,
``.inv3``, Zarr) are centred on the origin with extent = resolution x voxel spacing, in the file's units
(millimetres for the CT and MRI files). Values sit at cell centres, Mitsuba's convention.

Pseudo-paths ``marschner-lobb:N`` generate the Marschner-Lobb signal on an N^3 grid over [-1, 1]^3
(no file needed; see :mod:`dvr_mi.marschner_lobb`).
"""
from __future__ import annotations

import os
import plistlib
import re
import struct
import tarfile
from dataclasses import dataclass

import numpy as np

from .marschner_lobb import marschner_lobb_grid


class VolumeFileError(ValueError):
    """A volume file is missing, of an unknown type or corrupt (the message says which)."""


@dataclass(frozen=True)
class VolumeData:
    array: np.ndarray                  # (Z, Y, X) float32
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    source: str = ""

    @property
    def resolution(self):
        """(X, Y, Z) voxel counts."""
        z, y, x = self.array.shape
        return x, y, z

    @property
    def voxel_size(self):
        """(dx, dy, dz) world size of one voxel."""
        return tuple((hi - lo) / n for lo, hi, n in zip(self.bbox_min, self.bbox_max, self.resolution))


def centred(array, spacing=(1.0, 1.0, 1.0), source="") -> VolumeData:
    """A (Z, Y, X) array as a volume of the given (x, y, z) voxel spacing, centred on the origin."""
    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim != 3 or min(array.shape) < 1:
        raise VolumeFileError(f"volume {source or ''}: expected a 3-D array, got shape {list(array.shape)}")
    return VolumeData(array, *centred_box(array.shape[::-1], spacing), source)


SUFFIXES = (".vol", ".npy", ".nii", ".nii.gz", ".inv3", ".zarr")


def is_zarr(path: str) -> bool:
    """A Zarr store's path: a ``.zarr`` folder, or a node inside one.

    >>> is_zarr("ct.zarr"), is_zarr("ct.zarr/1"), is_zarr("ct.npy")
    (True, True, False)
    """
    return re.search(r"\.zarr(/|$)", path.lower().rstrip("/") + "/") is not None


def load_volume(path: str) -> VolumeData:
    """Load a scalar volume; raises :class:`VolumeFileError` with a clear message on bad input."""
    if path.startswith("marschner-lobb:"):
        try:
            n = int(path.split(":", 1)[1])
        except ValueError:
            raise VolumeFileError(f"volume '{path}': expected 'marschner-lobb:N' with an integer N") from None
        if not 2 <= n <= 1024:
            raise VolumeFileError(f"volume '{path}': N must lie in [2, 1024], got {n}")
        return VolumeData(marschner_lobb_grid(n), (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), path)
    lower = path.lower()
    loader = _load_zarr if is_zarr(path) else next((f for s, f in _LOADERS if lower.endswith(s)), None)
    if loader is None:
        raise VolumeFileError(
            f"volume file '{path}': unknown extension; supported: {', '.join(SUFFIXES)} "
            "and 'marschner-lobb:N'")
    if not (os.path.exists(path) if loader is _load_zarr else os.path.isfile(path)):
        raise VolumeFileError(f"volume file '{path}' not found")
    try:
        vol = loader(path)
    except VolumeFileError:
        raise
    except Exception as e:  # corrupt archives, truncated data, wrong headers
        raise VolumeFileError(f"volume file '{path}' could not be read: {type(e).__name__}: {e}") from None
    if vol.array.size == 0:
        raise VolumeFileError(f"volume file '{path}' holds no voxels")
    return vol


def _load_vol(path):
    nx, ny, nz, bbox = _vol_header(path)
    data = np.fromfile(path, dtype="<f4", offset=48)
    return VolumeData(data.reshape(nz, ny, nx).astype(np.float32), bbox[:3], bbox[3:], path)


def _load_npy(path):
    return centred(_npy_map(path), source=path)


def _load_nifti(path):
    img = _nifti(path)
    a = np.asarray(img.dataobj, dtype=np.float32).reshape(img.shape[:3])
    spacing = tuple(float(s) for s in img.header.get_zooms()[:3])
    return centred(np.transpose(a, (2, 1, 0)), spacing, path)   # NIfTI is (X, Y, Z)


def _load_inv3(path):
    with tarfile.open(path, "r:gz") as tar:
        members = {os.path.basename(m.name): m for m in tar.getmembers() if m.isfile()}
        if "main.plist" not in members:
            raise VolumeFileError(f"volume file '{path}': no main.plist in the InVesalius archive")
        meta = plistlib.loads(tar.extractfile(members["main.plist"]).read())
        matrix = meta["matrix"]
        raw = tar.extractfile(members[matrix["filename"]]).read()
    shape = tuple(int(s) for s in matrix["shape"])
    dtype = np.dtype(matrix["dtype"])
    if len(raw) != int(np.prod(shape)) * dtype.itemsize:
        raise VolumeFileError(
            f"volume file '{path}': matrix truncated, expected {np.prod(shape)} voxels of "
            f"{dtype}, found {len(raw)} bytes")
    a = np.frombuffer(raw, dtype=dtype).reshape(shape)           # (Z, Y, X)
    return centred(a, tuple(float(s) for s in meta["spacing"]), path)


def _load_zarr(path):
    arr, index, spacing = _zarr(path)
    return centred(np.asarray(arr[index], np.float32), spacing, path)


_LOADERS = ((".vol", _load_vol), (".npy", _load_npy), (".nii.gz", _load_nifti),
            (".nii", _load_nifti), (".inv3", _load_inv3))


# -- regions of a volume file (bricks) ------------------------------------------------------
def volume_header(path: str):
    """(resolution (X, Y, Z), bbox_min, bbox_max) of a volume file, without reading its voxels
    where the format allows (``.vol``, ``.npy``, NIfTI); other sources are read whole."""
    try:
        return _header(path)
    except VolumeFileError:
        raise
    except Exception as e:      # truncated or corrupt headers and data
        raise VolumeFileError(f"volume file '{path}' could not be read: {type(e).__name__}: {e}") from None


def _header(path):
    lower = path.lower()
    if lower.endswith(".npy") and os.path.isfile(path):
        a = _npy_map(path)
        spacing_box = centred_box(a.shape[2::-1], (1.0, 1.0, 1.0))
        return (a.shape[2], a.shape[1], a.shape[0]), *spacing_box
    if (lower.endswith(".nii") or lower.endswith(".nii.gz")) and os.path.isfile(path):
        img = _nifti(path)
        shape = img.shape[:3]
        return tuple(int(s) for s in shape), *centred_box(shape, tuple(float(s) for s in img.header.get_zooms()[:3]))
    if lower.endswith(".vol") and os.path.isfile(path):
        nx, ny, nz, bbox = _vol_header(path)
        return (nx, ny, nz), tuple(bbox[:3]), tuple(bbox[3:])
    if is_zarr(path) and os.path.exists(path):
        arr, _, spacing = _zarr(path)
        res = tuple(int(n) for n in arr.shape[:-4:-1])
        return res, *centred_box(res, spacing)
    vol = load_volume(path)
    return vol.resolution, vol.bbox_min, vol.bbox_max


def load_region(path: str, lo, hi) -> np.ndarray:
    """The voxels [lo, hi) (x, y, z index ranges) of a volume file as a (Z, Y, X) float32 array,
    reading only that region where the format allows: ``.npy`` and ``.vol`` row by row, NIfTI
    through nibabel's array proxy, Zarr only the chunks the region touches; other sources are
    read whole, then sliced."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    lower = path.lower()
    try:
        if lower.endswith(".npy") and os.path.isfile(path):
            a = _npy_map(path)
            if a.dtype.byteorder in ("=", "<", "|") and a.flags.c_contiguous:
                return _read_rows(path, a.offset, a.shape, a.dtype, lo, hi)
            return np.ascontiguousarray(a[z0:z1, y0:y1, x0:x1], np.float32)
        if (lower.endswith(".nii") or lower.endswith(".nii.gz")) and os.path.isfile(path):
            a = np.asarray(_nifti(path).dataobj[x0:x1, y0:y1, z0:z1], np.float32)
            return np.ascontiguousarray(np.transpose(a.reshape(a.shape[:3]), (2, 1, 0)))
        if lower.endswith(".vol") and os.path.isfile(path):
            nx, ny, nz, _ = _vol_header(path)
            return _read_rows(path, 48, (nz, ny, nx), np.dtype("<f4"), lo, hi)
        if is_zarr(path) and os.path.exists(path):
            arr, index, _ = _zarr(path)
            region = index[:-3] + (slice(z0, z1), slice(y0, y1), slice(x0, x1))
            return np.ascontiguousarray(arr[region], np.float32)
    except VolumeFileError:
        raise
    except (OSError, ValueError) as e:
        raise VolumeFileError(f"volume file '{path}': voxels {list(lo)}..{list(hi)} could not be read: "
                              f"{type(e).__name__}: {e}") from None
    return np.ascontiguousarray(load_volume(path).array[z0:z1, y0:y1, x0:x1])


def _read_rows(path, offset, shape, dtype, lo, hi):
    """Voxels [lo, hi) of a C-ordered (Z, Y, X) array stored at ``offset`` in a file, read one
    z-slice's run of rows at a time (plain reads, not a memory map: a mapped file's pages, read
    ahead by the kernel, count as the process's memory, 15x the region's size measured on a
    512^3 volume)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    nz, ny, nx = shape
    out = np.empty((z1 - z0, y1 - y0, x1 - x0), np.float32)
    row = nx * dtype.itemsize
    with open(path, "rb") as f:
        for k, z in enumerate(range(z0, z1)):
            f.seek(offset + (z * ny + y0) * row)
            block = np.fromfile(f, dtype=dtype, count=(y1 - y0) * nx)
            if block.size != (y1 - y0) * nx:
                raise ValueError(f"the file ends inside z-slice {z}")
            out[k] = block.reshape(y1 - y0, nx)[:, x0:x1]
    return out


def centred_box(resolution, spacing):
    """(bbox_min, bbox_max) of a grid of (x, y, z) ``resolution`` and ``spacing`` centred on the
    origin (the box :func:`centred` gives)."""
    half = [0.5 * n * s for n, s in zip(resolution, spacing)]
    return tuple(-h for h in half), tuple(half)


def _npy_map(path):
    a = np.load(path, mmap_mode="r", allow_pickle=False)
    if a.ndim == 4 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim != 3:
        raise VolumeFileError(f"volume file '{path}': expected a 3-D (Z, Y, X) array, got shape {list(a.shape)}")
    return a


def _nifti(path):
    try:
        import nibabel
    except ImportError:
        raise VolumeFileError(f"volume file '{path}': reading NIfTI needs nibabel (pip install nibabel)") from None
    img = nibabel.load(path)
    if len(img.shape) not in (3, 4) or (len(img.shape) == 4 and img.shape[3] != 1):
        raise VolumeFileError(f"volume file '{path}': expected a 3-D image, got shape {list(img.shape)}")
    return img


def _zarr(path):
    """(array, index of its (Z, Y, X) volume, spacing (x, y, z)) of a Zarr store: an array (its
    last three axes z, y, x, any before them of length 1), or an OME-Zarr multiscale image (a
    group: its first dataset, the full resolution; a dataset in one: that level), the spacing
    from the multiscale's ``scale`` transformations (1 for a plain array)."""
    try:
        import zarr
    except ImportError:
        raise VolumeFileError(f"volume file '{path}': reading Zarr needs zarr (pip install zarr)") from None
    try:
        node = zarr.open(path, mode="r")
    except Exception as e:                          # noqa: BLE001 (not a store, unreadable metadata)
        raise VolumeFileError(f"volume file '{path}': not a Zarr array or group ({type(e).__name__}: {e})") from None
    spacing = (1.0, 1.0, 1.0)
    if isinstance(node, zarr.Group):
        multiscale = _multiscale(node)
        if multiscale is None:
            raise VolumeFileError(f"volume file '{path}': a Zarr group without OME-Zarr 'multiscales' metadata; "
                                  f"name one of its arrays: {', '.join(sorted(node.array_keys())) or 'none'}")
        dataset = multiscale["datasets"][0]
        node, spacing = node[dataset["path"]], _ome_spacing(multiscale, dataset)
    else:
        parent, name = os.path.split(os.path.normpath(path))
        try:
            multiscale = _multiscale(zarr.open_group(parent, mode="r"))
        except Exception:                           # noqa: BLE001 (no group above: a plain array)
            multiscale = None
        dataset = next((d for d in (multiscale or {}).get("datasets", []) if d.get("path") == name), None)
        if dataset is not None:
            spacing = _ome_spacing(multiscale, dataset)
    shape = tuple(node.shape)
    if len(shape) < 3 or any(n != 1 for n in shape[:-3]):
        raise VolumeFileError(f"volume file '{path}': expected a 3-D (Z, Y, X) array (axes before them of "
                              f"length 1), got shape {list(shape)}")
    return node, (0,) * (len(shape) - 3) + (slice(None),) * 3, spacing


def _multiscale(group):
    """The first OME-Zarr multiscale of a group (0.4: ``multiscales``; 0.5: ``ome.multiscales``)."""
    attrs = dict(group.attrs)
    found = attrs.get("multiscales") or attrs.get("ome", {}).get("multiscales")
    return found[0] if found else None


def _ome_spacing(multiscale, dataset):
    """(x, y, z) spacing of a multiscale dataset: the product of its and the multiscale's
    ``scale`` transformations, the last three axes."""
    scale = None
    for t in dataset.get("coordinateTransformations", []) + multiscale.get("coordinateTransformations", []):
        if t.get("type") == "scale":
            s = np.asarray(t["scale"], np.float64)
            scale = s if scale is None else scale * s
    if scale is None:
        return (1.0, 1.0, 1.0)
    return tuple(float(v) for v in scale[-1:-4:-1])


def _vol_header(path):
    """(nx, ny, nz, bbox) of a Mitsuba .vol file, checked: version 3, float32, one channel, and
    as many voxels in the file as the header says."""
    with open(path, "rb") as f:
        head = f.read(48)
    if len(head) < 48 or head[:3] != b"VOL":
        raise VolumeFileError(f"volume file '{path}': not a Mitsuba .vol file (bad header)")
    version, enc, nx, ny, nz, nc = head[3], *struct.unpack("<5i", head[4:24])
    if version != 3 or enc != 1:
        raise VolumeFileError(
            f"volume file '{path}': only .vol version 3 with float32 data (encoding 1) is "
            f"supported, got version {version}, encoding {enc}")
    if nc != 1:
        raise VolumeFileError(f"volume file '{path}': has {nc} channels; a scalar field needs 1")
    if min(nx, ny, nz) < 1:
        raise VolumeFileError(f"volume file '{path}': resolution {nx}x{ny}x{nz} is empty")
    held = (os.path.getsize(path) - 48) // 4
    if held != nx * ny * nz:
        raise VolumeFileError(
            f"volume file '{path}': truncated, header says {nx}x{ny}x{nz} = {nx * ny * nz} voxels, "
            f"file holds {held}")
    return nx, ny, nz, struct.unpack("<6f", head[24:48])
