"""NRRD, MetaImage and VTK image data, each read by the library that defines or keeps the
format, in RAS world axes (:mod:`dvr_mi.volumes.files`):

* NRRD (``.nrrd``, ``.nhdr`` + a data file): ``pynrrd``, the reference reader in Python (pure
  Python; raw, ASCII, gzip and bzip2 encodings, detached data files). ``space directions`` and
  ``space origin`` place the grid; ``space`` names its patient axes (LPS files are turned to RAS,
  a file without ``space`` is taken as it is).
* MetaImage (``.mha``, ``.mhd`` + a data file): SimpleITK, ITK's own reader of its own format
  (MetaIO: ``ElementDataFile`` lists, zlib ``CompressedData``, ``TransformMatrix``). ITK's
  physical space is LPS.
* VTK image data (``.vti``): VTK's ``vtkXMLImageDataReader``. Its origin, spacing and
  ``Direction`` are taken as world coordinates (VTK has no patient axes); point data is used,
  else cell data (whose samples sit half a cell further in).

A 2-D image is a volume one slice thick (its thickness the smaller in-plane spacing). A file
with several components per voxel, or with a time axis (a 4-D MetaImage, a NRRD axis of kind
``time``), gives the component or frame its :class:`dvr_mi.volumes.files.Pick` chooses. Memory: a float32 NRRD's array is the volume
itself; MetaImage and ``.vti`` hold the library's array and the float32 volume together while
converting, then only the volume.
"""
from __future__ import annotations

import os
import re
import zlib

import numpy as np

from .volume import LPS, VolumeFileError, in_frame

#: NRRD ``space`` values -> the signs that turn their axes into RAS.
NRRD_SPACES = {
    "right-anterior-superior": (1, 1, 1), "ras": (1, 1, 1),
    "left-anterior-superior": (-1, 1, 1), "las": (-1, 1, 1),
    "left-posterior-superior": LPS, "lps": LPS,
    "scanner-xyz": (1, 1, 1), "3d-right-handed": (1, 1, 1),
}


def _as_3d(array, spacing, origin, direction):
    """A 2-D (Y, X) image with 2-D geometry as a one-slice 3-D volume; 3-D passes through."""
    if array.ndim == 3:
        return array, spacing, origin, direction
    lin = np.eye(3)
    lin[:2, :2] = np.asarray(direction, np.float64).reshape(2, 2)
    return array[None], (*spacing, min(spacing)), (*origin, 0.0), lin


# -- NRRD -------------------------------------------------------------------------------------
#: NRRD axis kinds that are axes of space (the others: time, or the components of a voxel).
NRRD_SPACE_KINDS = ("domain", "space")


def load_nrrd(path: str, pick):
    """A NRRD file (``.nrrd``, or a detached ``.nhdr`` header and its data file): its axes of
    space (kinds ``domain``/``space``, or all where it states no kinds), an axis of kind
    ``time`` (the frame ``pick`` chooses) and an axis of another kind (``vector``, ``RGB-color``,
    ``list``, ...: the component ``pick`` chooses)."""
    import nrrd
    header = _nrrd_header(path)
    try:
        data, header = nrrd.read(path, index_order="C")
    except FileNotFoundError as e:
        raise VolumeFileError(f"volume file '{path}': the data file '{e.filename}' it names is missing") from None
    except nrrd.NRRDError as e:
        raise VolumeFileError(f"volume file '{path}': {_nrrd_problem(str(e), header)}") from None
    except (ValueError, EOFError, OSError, zlib.error) as e:       # a data stream that ends early
        raise VolumeFileError(f"volume file '{path}': truncated or corrupt {header.get('encoding', 'raw')} data: "
                              f"sizes {list(header['sizes'])} of {header.get('type')} need more than it holds "
                              f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'ends early'})") from None
    dim = int(header["dimension"])
    kinds = [str(k).lower() for k in header.get("kinds", [])] or ["domain"] * dim
    spatial = [i for i, k in enumerate(kinds) if k in NRRD_SPACE_KINDS]
    times = [i for i, k in enumerate(kinds) if k == "time"]
    others = [i for i, k in enumerate(kinds) if k not in NRRD_SPACE_KINDS and k != "time"]
    if len(spatial) not in (2, 3) or len(times) > 1 or len(others) > 1 or data.ndim != dim:
        raise VolumeFileError(f"volume file '{path}': a {dim}-D NRRD of sizes {list(header['sizes'])} (kinds "
                              f"{header.get('kinds', '?')}); a volume is one 3-D (or 2-D) image, with at most "
                              "one time axis and one axis of components")
    # C order: the file's axis i (the fastest first) is the array's axis dim - 1 - i
    data = pick.take(data, path, frames=dim - 1 - times[0] if times else None,
                     components=dim - 1 - others[0] if others else None)
    n = len(spatial)
    directions = header.get("space directions")
    if directions is not None:
        lin = np.asarray(directions, np.float64)
        lin = lin[spatial] if lin.ndim == 2 and len(lin) == dim else lin
        if lin.shape != (n, n) or not np.all(np.isfinite(lin)):
            raise VolumeFileError(f"volume file '{path}': 'space directions' {lin.tolist()} is not one "
                                  f"{n}-vector per axis")
        spacing, direction = np.linalg.norm(lin, axis=1), (lin / np.linalg.norm(lin, axis=1)[:, None]).T
    else:
        spacings = np.asarray(header.get("spacings", [1.0] * dim), np.float64)
        spacing = np.nan_to_num(spacings[spatial] if len(spacings) == dim else spacings, nan=1.0)
        direction = np.eye(n)
    origin = np.asarray(header.get("space origin", [0.0] * n), np.float64)
    space = str(header.get("space", "")).lower()
    if space and space not in NRRD_SPACES:
        raise VolumeFileError(f"volume file '{path}': NRRD space '{space}' is not one of "
                              f"{', '.join(sorted(NRRD_SPACES))}")
    array, spacing, origin, direction = _as_3d(data, tuple(spacing), tuple(origin), direction)
    return in_frame(array.astype(np.float32, copy=False), spacing, origin, direction, path,
                    axes=NRRD_SPACES.get(space, (1, 1, 1)))


load_nrrd.picks = True


def _nrrd_header(path):
    import nrrd
    try:
        return nrrd.read_header(path)
    except nrrd.NRRDError as e:
        raise VolumeFileError(f"volume file '{path}': not a readable NRRD header ({e})") from None


def _nrrd_problem(message, header):
    if "encoding" in message.lower() or "unsupported" in message.lower():
        return f"unsupported NRRD encoding '{header.get('encoding')}' ({message})"
    if "size" in message.lower() or "shape" in message.lower() or "elements" in message.lower():
        return f"truncated: the data holds fewer voxels than its sizes {list(header['sizes'])} say ({message})"
    return message.splitlines()[0]


# -- MetaImage --------------------------------------------------------------------------------
METAIO_TYPES = {"MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
                "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
                "MET_DOUBLE": 8}


def metaimage_fields(path: str) -> dict:
    """The ``Key = Value`` lines of a MetaImage header, up to ``ElementDataFile`` (its last)."""
    fields = {}
    with open(path, "rb") as f:
        for raw in f:
            line = raw.decode("latin-1").strip()
            key, sep, value = line.partition("=")
            if not sep:
                if line:
                    break
                continue
            fields[key.strip()] = value.strip()
            if key.strip() == "ElementDataFile":
                break
    if "DimSize" not in fields or "ElementDataFile" not in fields:
        raise VolumeFileError(f"volume file '{path}': not a MetaImage header (no DimSize or ElementDataFile)")
    return fields


def _check_metaimage(path):
    """Refuse, by name, what ITK would report in many lines: a missing data file, a data file
    that is too short."""
    fields = metaimage_fields(path)
    name = fields["ElementDataFile"]
    if name.upper() in ("LOCAL", "LIST") or re.search(r"%\d*d", name):
        return
    data = os.path.join(os.path.dirname(os.path.abspath(path)), name)
    if not os.path.isfile(data):
        raise VolumeFileError(f"volume file '{path}': the data file '{name}' named by ElementDataFile is missing")
    compressed = fields.get("CompressedData", "False").lower() == "true"
    size = METAIO_TYPES.get(fields.get("ElementType", ""), 0)
    need = int(np.prod([int(v) for v in fields["DimSize"].split()])) * size * \
        int(fields.get("ElementNumberOfChannels", "1"))
    if not compressed and size and int(fields.get("HeaderSize", "0")) == 0 and os.path.getsize(data) < need:
        raise VolumeFileError(f"volume file '{path}': truncated: its data file '{name}' holds "
                              f"{os.path.getsize(data)} bytes, DimSize {fields['DimSize']} of "
                              f"{fields['ElementType']} needs {need}")


def load_metaimage(path: str, pick):
    """A MetaImage (``.mha``, or a ``.mhd`` header and its data file) through SimpleITK; the
    frame or component ``pick`` chooses."""
    import SimpleITK as sitk
    _check_metaimage(path)
    reader = sitk.ImageFileReader()
    reader.SetImageIO("MetaImageIO")
    reader.SetFileName(path)
    try:
        image = reader.Execute()
    except RuntimeError as e:
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        detail = next((ln for ln in lines if "rror" in ln and "itk::ERROR" not in ln), lines[-1] if lines else "")
        raise VolumeFileError(f"volume file '{path}': SimpleITK could not read it: {detail}") from None
    return _from_sitk(image, path, pick)


load_metaimage.picks = True


def _from_sitk(image, path, pick):
    import SimpleITK as sitk
    n = image.GetDimension()
    if n not in (2, 3, 4):
        raise VolumeFileError(f"volume file '{path}': a {n}-D image; a volume is 3-D (or 2-D, or 4-D with frames)")
    array = sitk.GetArrayViewFromImage(image)             # ([T], Z, Y, X, [C]), x fastest
    many = image.GetNumberOfComponentsPerPixel() > 1
    array = np.asarray(pick.take(array, path, frames=0 if n == 4 else None, components=array.ndim - 1 if many else None),
                       np.float32)
    direction = np.asarray(image.GetDirection(), np.float64).reshape(n, n)  # columns: index axes
    spacing, origin = image.GetSpacing(), image.GetOrigin()
    if n == 4:                                          # the time axis is the 4th index axis
        n, direction, spacing, origin = 3, direction[:3, :3], spacing[:3], origin[:3]
    array, spacing, origin, direction = _as_3d(np.array(array, np.float32), spacing, origin, direction)
    return in_frame(array, spacing, origin, direction, path, axes=LPS)


# -- VTK image data ---------------------------------------------------------------------------
def load_vti(path: str, pick):
    """VTK XML image data (``.vti``): its point scalars (else its cell scalars; the component
    ``pick`` chooses of a vector array), placed by its origin, spacing and direction."""
    try:
        from vtkmodules.util.misc import calldata_type
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.util.vtkConstants import VTK_STRING
        from vtkmodules.vtkCommonCore import vtkCommand
        from vtkmodules.vtkIOXML import vtkXMLImageDataReader
    except ImportError:
        raise VolumeFileError(f"volume file '{path}': reading .vti needs VTK (pip install vtk)") from None
    reader = vtkXMLImageDataReader()
    errors = []

    @calldata_type(VTK_STRING)
    def on_error(_obj, _event, message):
        errors.append(message)
    reader.AddObserver(vtkCommand.ErrorEvent, on_error)     # the error becomes the exception's message
    if not reader.CanReadFile(path):
        raise VolumeFileError(f"volume file '{path}': not a VTK XML image data file")
    reader.SetFileName(path)
    reader.Update()
    image = reader.GetOutput()
    found = _vtk_scalars(image)
    if errors or found is None:
        detail = _vtk_error(errors) if errors else "no point or cell data array"
        raise VolumeFileError(f"volume file '{path}': VTK could not read it: {detail}")
    values, shape, shift = found
    if values.GetNumberOfTuples() != int(np.prod(shape)):
        raise VolumeFileError(f"volume file '{path}': truncated: array '{values.GetName()}' holds "
                              f"{values.GetNumberOfTuples()} values, the extent {shape} needs {int(np.prod(shape))}")
    c = values.GetNumberOfComponents()
    array = vtk_to_numpy(values).reshape(tuple(shape[::-1]) + (c,))       # VTK: x fastest
    array = np.asarray(pick.take(array, path, components=3 if c > 1 else None)
                       if c > 1 else pick.take(array[..., 0], path), np.float32)
    matrix = image.GetDirectionMatrix()
    direction = np.array([[matrix.GetElement(i, j) for j in range(3)] for i in range(3)])
    spacing = np.asarray(image.GetSpacing(), np.float64)
    origin = np.asarray(image.GetOrigin(), np.float64) + direction @ (shift * spacing)
    return in_frame(array, spacing, origin, direction, path)


load_vti.picks = True


def _vtk_scalars(image):
    """(array, (X, Y, Z) sample counts, shift of the first sample in cells) of an image's point
    scalars, else its cell scalars (samples at cell centres); None without either."""
    dims = list(image.GetDimensions())
    for data, cells in ((image.GetPointData(), False), (image.GetCellData(), True)):
        values = data.GetScalars() or (data.GetArray(0) if data.GetNumberOfArrays() else None)
        if values is not None:
            shape = [max(d - 1, 1) for d in dims] if cells else dims
            return values, shape, np.array([0.5 if cells and d > 1 else 0.0 for d in dims])
    return None


def _vtk_error(errors):
    """VTK's first error message without its source line and object address."""
    lines = [ln.strip() for e in errors for ln in str(e).splitlines()
             if ln.strip() and not ln.strip().startswith("ERROR: In ")]
    return re.sub(r"^vtk\w+ \(0x[0-9a-f]+\): ", "", lines[0] if lines else "unknown error")[:300]
