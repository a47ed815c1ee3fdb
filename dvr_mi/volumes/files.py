"""Scalar volumes from files, in their physical place: ``.vol``, ``.npy``, NIfTI, InVesalius,
Zarr (an array, or an OME-Zarr multiscale image: ``image.zarr`` its full-resolution level,
``image.zarr/N`` the level stored as dataset ``N``), DICOM (:mod:`dvr_mi.volumes.dicom`), NRRD,
MetaImage and VTK image data (:mod:`dvr_mi.volumes.formats`).

:func:`load_volume` returns a :class:`VolumeData`: a float32 array in Mitsuba's (Z, Y, X) layout
(x fastest), the box it fills in its own frame (centred on the origin, extent = resolution x
voxel spacing, in the file's length unit: millimetres for medical files) and the file's
placement of that box in the world (:attr:`VolumeData.frame`: spacing, origin and direction
as one 4x4 matrix). Values sit at cell centres, Mitsuba's convention; a file's origin is the
centre of its first voxel (DICOM, NRRD, ITK, NIfTI and VTK all say so). World space is RAS
(x to the patient's right, y anterior, z superior, as NIfTI and 3D Slicer): DICOM, NRRD in
``left-posterior-superior`` and MetaImage (ITK's LPS) are turned into it. :func:`dvr_mi.volumes.volume.placement`
gives the frame a renderer uses: the file's (``"file"``), or the same orientation with the box
centred on the origin (``"centred"``). Files without a position (``.npy``, ``.inv3``, Zarr) are
centred either way; a ``.vol`` file's box is its position.

Pseudo-paths ``marschner-lobb:N`` generate the Marschner-Lobb signal on an N^3 grid over [-1, 1]^3
(no file needed; see :mod:`dvr_mi.volumes.marschner_lobb`).
"""
from __future__ import annotations

import os
import plistlib
import re
import struct
import tarfile
import warnings
from dataclasses import dataclass, replace

import numpy as np

from .marschner_lobb import marschner_lobb_grid
from .volume import VolumeData, VolumeFileError, VolumeHeader, boxed, centred, centred_box, framed
from .dicom import dicom_slices, is_dicom, load_dicom
from .formats import load_metaimage, load_nrrd, load_vti


SUFFIXES = (".vol", ".npy", ".nii", ".nii.gz", ".inv3", ".zarr", ".dcm", ".nrrd", ".nhdr", ".mha", ".mhd",
            ".vti")


def is_zarr(path: str) -> bool:
    """A Zarr store's path: a ``.zarr`` folder, or a node inside one.

    >>> is_zarr("ct.zarr"), is_zarr("ct.zarr/1"), is_zarr("ct.npy")
    (True, True, False)
    """
    return re.search(r"\.zarr(/|$)", path.lower().rstrip("/") + "/") is not None


@dataclass(frozen=True)
class Pick:
    """Which 3-D volume of a file to read: ``frame`` (of a 4-D file, a time series; from 0) and
    ``component`` (of a file with several values per voxel: an index from 0, or ``"magnitude"``,
    their Euclidean norm). None: the file must hold one. ``dvr-mi --frame/--component`` and
    ``tfmedium``'s ``frame``/``component``."""
    frame: int | None = None
    component: int | str | None = None

    @staticmethod
    def of(frame=None, component=None):
        """A checked :class:`Pick` (``component`` a string of the command line: ``"2"``, ``"magnitude"``)."""
        if frame is not None and int(frame) < 0:
            raise VolumeFileError(f"frame must be >= 0, got {frame}")
        if isinstance(component, str) and component.strip().lower() != "magnitude":
            try:
                component = int(component)
            except ValueError:
                raise VolumeFileError(f"component must be an index (0, 1, ...) or 'magnitude', got '{component}'") \
                    from None
        elif isinstance(component, str):
            component = "magnitude"
        if isinstance(component, int) and component < 0:
            raise VolumeFileError(f"component must be >= 0 or 'magnitude', got {component}")
        return Pick(None if frame is None else int(frame), component)

    @property
    def chosen(self) -> bool:
        return self.frame is not None or self.component is not None

    def take(self, array, path, frames=None, components=None):
        """``array`` with its frame axis (index ``frames``) and component axis (``components``)
        taken as chosen: a frame's values, a component's or the magnitude. An axis of length 1
        needs no choice; a longer one does, and a choice the file has no axis for, or out of its
        range, is refused naming the range.

        >>> Pick(frame=1).take(np.arange(8.0).reshape(2, 1, 2, 2), "t.nii", frames=0).tolist()
        [[[4.0, 5.0], [6.0, 7.0]]]
        >>> Pick(component="magnitude").take(np.array([[[[3.0, 4.0]]]]), "v.mha", components=3).tolist()
        [[[5.0]]]
        """
        if components is not None:
            array = self._take(array, path, components, "component", self.component,
                               f"{array.shape[components]} components per voxel",
                               " or 'magnitude' (their norm)")
            if frames is not None and frames > components:
                frames -= 1                         # the axes after the one taken move down
        elif self.component is not None:
            raise VolumeFileError(f"volume file '{path}': component {self.component!r}: the file holds one value "
                                  "per voxel")
        if frames is not None:
            array = self._take(array, path, frames, "frame", self.frame, f"{array.shape[frames]} frames (a 4-D image)", "")
        elif self.frame is not None:
            raise VolumeFileError(f"volume file '{path}': frame {self.frame}: the file holds one frame (a 3-D image)")
        return array

    @staticmethod
    def _take(array, path, axis, name, value, holds, more):
        n = array.shape[axis]
        if value is None:
            if n == 1:
                return np.take(array, 0, axis=axis)
            raise VolumeFileError(f"volume file '{path}': {holds}; choose one with {name} 0..{n - 1}{more} "
                                  f"(dvr-mi --{name}, tfmedium '{name}')")
        if value == "magnitude":
            return np.sqrt(np.sum(np.square(np.asarray(array, np.float64)), axis=axis)).astype(np.float32)
        if value >= n:
            raise VolumeFileError(f"volume file '{path}': {name} {value} is out of range: it holds {holds}, "
                                  f"{name} 0..{n - 1}")
        return np.take(array, value, axis=axis)


def load_volume(path, series=None, pick=None) -> VolumeData:
    """Load a scalar volume (a path, or a list of DICOM slice files; ``series``: the DICOM
    ``SeriesInstanceUID`` to read from a folder of several; ``pick``: a :class:`Pick`, the frame
    or component of a 4-D or multi-component file); raises :class:`VolumeFileError`
    with a clear message on bad input."""
    if not isinstance(path, str):
        return _checked(path, lambda p: load_dicom(p, series), pick)
    if path.startswith("marschner-lobb:"):
        try:
            n = int(path.split(":", 1)[1])
        except ValueError:
            raise VolumeFileError(f"volume '{path}': expected 'marschner-lobb:N' with an integer N") from None
        if not 2 <= n <= 1024:
            raise VolumeFileError(f"volume '{path}': N must lie in [2, 1024], got {n}")
        return boxed(marschner_lobb_grid(n), (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), path)
    loader = _loader(path)
    if loader is None:
        raise VolumeFileError(
            f"volume file '{path}': unknown extension; supported: {', '.join(SUFFIXES)}, a DICOM folder "
            "or file, and 'marschner-lobb:N'")
    if not os.path.exists(path.rstrip("/")):
        raise VolumeFileError(f"volume file '{path}' not found")
    if series is not None:
        if loader is not load_dicom:
            raise VolumeFileError(f"volume file '{path}': a series applies to DICOM folders only")
        return _checked(path, lambda p: load_dicom(p, series), pick)
    return _checked(path, loader, pick)


def _loader(path):
    lower = path.lower()
    if is_zarr(path):
        return _load_zarr
    found = next((f for s, f in _LOADERS if lower.endswith(s)), None)
    found = found or {".nrrd": load_nrrd, ".nhdr": load_nrrd, ".mha": load_metaimage, ".mhd": load_metaimage,
                      ".vti": load_vti}.get(os.path.splitext(lower)[1])
    return found or (load_dicom if is_dicom(path) else None)


def _checked(path, loader, pick=None):
    """``loader(path)`` checked; a loader of files with frames or components (its ``picks`` attribute)
    is given ``pick``, another refuses a chosen one (its files hold one volume)."""
    pick = pick or Pick()
    if getattr(loader, "picks", False):
        vol = _checked_call(path, lambda: loader(path, pick))
    else:
        vol = _checked_call(path, lambda: loader(path))
        pick.take(vol.array, path)                  # a chosen frame or component is refused by name
    if vol.array.size == 0:
        raise VolumeFileError(f"volume file '{path}' holds no voxels")
    return vol


def _load_vol(path):
    nx, ny, nz, bbox = _vol_header(path)
    data = np.fromfile(path, dtype="<f4", offset=48)
    return boxed(data.reshape(nz, ny, nx).astype(np.float32), bbox[:3], bbox[3:], path, placed=True)


def _load_npy(path):
    return centred(_npy_map(path), source=path)


def _load_nifti(path, pick):
    """A NIfTI image: (X, Y, Z), then time (its 4th axis) and the components of a vector
    (its 5th) where it has them, chosen by ``pick``."""
    img = _nifti(path)
    n = len(img.shape)
    a = pick.take(np.asarray(img.dataobj, dtype=np.float32), path, frames=3 if n >= 4 else None,
                  components=4 if n >= 5 else None)
    a = np.transpose(a, (2, 1, 0))
    return VolumeData(**vars(_nifti_header(img, path)), array=np.ascontiguousarray(a))   # NIfTI is (X, Y, Z)


_load_nifti.picks = True


def _nifti_header(img, path):
    """A NIfTI image's header: placed by the voxel-to-RAS affine it states (its sform, else its
    qform); centred with its voxel size when it states neither."""
    res = tuple(int(n) for n in img.shape[:3])
    for get in (img.header.get_sform, img.header.get_qform):
        affine, code = get(coded=True)
        if affine is not None and code > 0:
            lin = np.asarray(affine, np.float64)[:3, :3]
            return framed(res, np.linalg.norm(lin, axis=0), np.asarray(affine)[:3, 3], lin, path)
    return VolumeHeader(res, *centred_box(res, tuple(float(s) for s in img.header.get_zooms()[:3])), path)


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
    vol = centred(a, tuple(float(s) for s in meta["spacing"]), path)
    return replace(vol, units="HU") if str(meta.get("modality", "")).upper() == "CT" else vol


def _load_zarr(path):
    arr, index, spacing = _zarr(path)
    return centred(np.asarray(arr[index], np.float32), spacing, path)


_LOADERS = ((".vol", _load_vol), (".npy", _load_npy), (".nii.gz", _load_nifti),
            (".nii", _load_nifti), (".inv3", _load_inv3))


# -- regions of a volume file (bricks) ------------------------------------------------------
def volume_header(path: str, series=None) -> VolumeHeader:
    """The :class:`VolumeHeader` of a volume file, without reading its voxels where the format
    allows (``.vol``, ``.npy``, NIfTI, Zarr, a DICOM series of single-frame slices); other
    sources are read whole."""
    if series is not None or not reads_regions(path):
        return region_reader(path, series)[0]
    return _checked_call(path, lambda: _header(path))


def _header(path):
    """The header of a file :func:`reads_regions` reads by region."""
    lower = path.lower()
    if lower.endswith(".npy") and os.path.isfile(path):
        res = _npy_map(path).shape[2::-1]
        return VolumeHeader(res, *centred_box(res, (1.0, 1.0, 1.0)), path)
    if (lower.endswith(".nii") or lower.endswith(".nii.gz")) and os.path.isfile(path):
        return _nifti_header(_nifti(path), path)
    if lower.endswith(".vol") and os.path.isfile(path):
        nx, ny, nz, bbox = _vol_header(path)
        return VolumeHeader((nx, ny, nz), tuple(bbox[:3]), tuple(bbox[3:]), path, placed=True)
    if is_zarr(path) and os.path.exists(path):
        arr, _, spacing = _zarr(path)
        res = tuple(int(n) for n in arr.shape[:-4:-1])
        return VolumeHeader(res, *centred_box(res, spacing), path)
    raise VolumeFileError(f"volume file '{path}': no header of its own to read")


def region_reader(path: str, series=None, pick=None):
    """(header, read) of a volume file, ``read(lo, hi)`` its voxels [lo, hi) (x, y, z) as a
    (Z, Y, X) float32 array, each reading only what it needs where the format allows:
    :func:`volume_header` and :func:`load_region` (``.npy``, ``.vol``, NIfTI, Zarr), the slices'
    headers and then only the region's slices (a DICOM series of single-frame slices,
    :class:`dvr_mi.volumes.dicom.SliceSeries`); other files are read once, whole."""
    if pick is not None and pick.chosen:        # a frame or component of a file: read whole
        vol = load_volume(path, series, pick)
        return vol.header, lambda lo, hi: np.ascontiguousarray(vol.array[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]])
    if series is None and reads_regions(path):
        return volume_header(path), lambda lo, hi: load_region(path, lo, hi)
    if isinstance(path, str) and os.path.exists(path.rstrip("/")) and _loader(path) is load_dicom:
        slices = _checked_call(path, lambda: dicom_slices(path, series))
        if slices is not None:
            return slices.header, lambda lo, hi: _checked_call(path, lambda: slices.pixels(lo, hi))
    vol = load_volume(path, series)
    return vol.header, lambda lo, hi: np.ascontiguousarray(vol.array[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]])


def _checked_call(path, fn):
    """``fn()``, an unexpected error of a reader as a :class:`VolumeFileError` naming ``path``."""
    try:
        return fn()
    except VolumeFileError:
        raise
    except Exception as e:  # corrupt headers, truncated data
        raise VolumeFileError(f"volume file '{path}' could not be read: {type(e).__name__}: "
                              f"{(str(e).splitlines() or [''])[0]}") from None


def reads_regions(path: str) -> bool:
    """Whether :func:`volume_header` and :func:`load_region` read a file's header and a region
    without its other voxels (``.npy``, ``.vol``, NIfTI, Zarr); other files are read whole."""
    lower = path.lower()
    return (lower.endswith((".npy", ".vol", ".nii", ".nii.gz")) and os.path.isfile(path)) or \
        (is_zarr(path) and os.path.exists(path))


def load_region(path: str, lo, hi) -> np.ndarray:
    """The voxels [lo, hi) (x, y, z index ranges) of a volume file as a (Z, Y, X) float32 array,
    reading only that region where the format allows: ``.npy`` and ``.vol`` row by row, NIfTI
    through nibabel's array proxy, Zarr only the chunks the region touches; other sources as
    :func:`region_reader` reads them (a DICOM series: the region's slices; else whole)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    lower = path.lower()
    try:
        if lower.endswith(".npy") and os.path.isfile(path):
            a = _npy_map(path)
            if a.dtype.byteorder in ("=", "<", "|") and a.flags.c_contiguous:
                return _read_rows(path, a.offset, a.shape, a.dtype, lo, hi)
            return np.ascontiguousarray(a[z0:z1, y0:y1, x0:x1], np.float32)
        if (lower.endswith(".nii") or lower.endswith(".nii.gz")) and os.path.isfile(path):
            img = _nifti(path)
            n = len(img.shape)
            a = Pick().take(np.asarray(img.dataobj[x0:x1, y0:y1, z0:z1], np.float32), path,
                            frames=3 if n >= 4 else None, components=4 if n >= 5 else None)
            return np.ascontiguousarray(np.transpose(a, (2, 1, 0)))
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
    return region_reader(path)[1](lo, hi)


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
    with warnings.catch_warnings():             # nibabel's notes on odd headers: the error says what matters
        warnings.simplefilter("ignore")
        img = nibabel.load(path)
    if len(img.shape) not in (3, 4, 5):
        raise VolumeFileError(f"volume file '{path}': a {len(img.shape)}-D image of shape {list(img.shape)}; a "
                              "volume is 3-D (with frames: 4-D, with vector components: 5-D)")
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
