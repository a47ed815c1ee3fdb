import os
import random

import numpy as np
import pytest

import dvr_mi  # noqa: F401  (LLVM check + plugin registration, before mitsuba is used)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")   # at collection time too (parametrize values use mi types)

SCENES = os.path.join(os.path.dirname(__file__), "..", "scenes")
CT_HEAD = "/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
MRI_HEAD = "/usr/share/mricron/templates/ch2.nii.gz"
#: ITK's example images: MetaImage and NRRD headers with their raw data (Debian insighttoolkit5-examples).
ITK_DATA = "/usr/share/doc/insighttoolkit5-examples/examples/Data"


#: Debian package of each real data set the tests read (installed by .ci/setup-env).
DATA_PACKAGES = {CT_HEAD: "invesalius-examples", MRI_HEAD: "mricron-data", ITK_DATA: "insighttoolkit5-examples"}


def package_file(package, *parts):
    """A data file shipped inside an installed Python package (nibabel's and pydicom's test files)."""
    import importlib.util
    return os.path.join(os.path.dirname(importlib.util.find_spec(package).origin), *parts)


#: Scanner files inside the reader packages' wheels.
PYDICOM_FILES = ("pydicom", "data", "test_files")
NIBABEL_DICOM = ("nibabel", "nicom", "tests", "data")


#: float32's unit roundoff: the largest relative error of one rounding.
U32 = 2.0 ** -24


def float32_rtol(samples, ops=4):
    """The relative difference allowed between two float32 renders of the same integral that
    composite the same ``samples`` along a ray in another grouping or order (a brick's part of
    each ray, back to front against front to back, with and without skipping).

    Every sample's term passes about ``ops`` roundings (its optical depth added to the running
    sum, the exponential, the product with its colour, the sum into the ray's radiance), each at
    most ``U32`` relative; the terms are positive, so neither order's result is off by more than
    ``ops * samples * U32`` of itself, and the two differ by at most that (a worst case: the
    errors of one CPU and another add up to it in any pattern, whichever bits an AMD and an Intel
    core round differently, such as their approximate reciprocals before Newton's step).

    Worked numbers: the 21^3 test grid's diagonal at half-voxel steps is 73 samples: 1.74e-5
    (measured 1.09e-5 on an AMD EPYC, under 1e-5 on an Intel Xeon)."""
    return ops * samples * U32


def under_ci():
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_data(path): the test reads a real data set from a Debian package")


def pytest_runtest_setup(item):
    """A test marked ``needs_data(path)`` is skipped where the data set is absent, and fails
    under CI (CI=true), where .ci/setup-env installs it: CI never skips real data silently."""
    for mark in item.iter_markers("needs_data"):
        path = mark.args[0]
        if not os.path.exists(path):
            msg = f"{path} absent: apt-get install {DATA_PACKAGES.get(path, '(its Debian package)')}"
            if under_ci():
                pytest.fail(f"real data missing under CI: {msg}", pytrace=False)
            pytest.skip(msg)


@pytest.fixture(autouse=True)
def rgb_variant():
    """Every test starts in llvm_ad_rgb (tests that switch variants get it back)."""
    mi.set_variant("llvm_ad_rgb")
    yield
    mi.set_variant("llvm_ad_rgb")


def scene_path(name):
    return os.path.join(SCENES, name)


def perspective(origin, res, *, target=(0, 0, 0), up=(0, 0, 1), fov=40, spp=1, sampler="independent",
                rfilter="box", **film):
    """A perspective sensor (dict) at ``origin`` looking at ``target``, with a film of res x res
    (or (width, height)) pixels, box-filtered unless ``rfilter`` is None (Mitsuba's default
    then), more film keys from ``film``, and ``spp`` samples of the ``sampler`` type."""
    w, h = (res, res) if isinstance(res, int) else res
    f = {"type": "hdrfilm", "width": w, "height": h, **film}
    if rfilter is not None:
        f["rfilter"] = {"type": rfilter}
    smp = {"type": sampler, "sample_count": spp} if isinstance(sampler, str) else sampler
    return {"type": "perspective", "fov": fov, "to_world": mi.ScalarTransform4f().look_at(list(origin), list(target), list(up)),
            "film": f, "sampler": smp}


def first_medium(scene):
    """The interior medium of the scene's first shape that has one."""
    return next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)


def ortho_cube_scene(interior, *, integrator=None, background=0.5, res=48, spp=1, extra=None):
    """Cube [-1,1]^3 seen along -z by an orthographic camera covering [-1.5, 1.5]^2: with res a
    multiple of 3 * 2 pixel edges fall on the cube's edges, so each pixel is inside (D = 2) or out."""
    d = {
        "type": "scene",
        "integrator": integrator or {"type": "dvr", "jitter": False, "termination": 1.0},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]) @ mi.ScalarTransform4f().scale([1.5, 1.5, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": interior},
    }
    if background is not None:
        d["env"] = {"type": "constant", "radiance": background}
    d.update(extra or {})
    return mi.load_dict(d)


def inside_mask(res):
    """Pixels of ortho_cube_scene wholly inside the cube's square."""
    c = (np.arange(res) + 0.5) / res * 3.0 - 1.5
    m = np.abs(c) < 1.0
    return m[:, None] & m[None, :]


def constant_grid(value, n=4):
    return {"type": "gridvolume", "data": mi.TensorXf(np.full((n, n, n, 1), value, np.float32)),
            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)}


def emission_absorption(c, sigma, D, bg):
    """Closed form for a constant medium: c (1 - exp(-sigma D)) + bg exp(-sigma D)."""
    T = np.exp(-sigma * D)
    return c * (1 - T) + bg * T


def stepped_split(**params):
    """A ``dvr`` integrator with quadrature ``split`` on its stepped walk: steps of ``step_size``
    shaded at their midpoints, as it walks with shading ``single_scatter`` (with ``emission`` and
    ``phong`` it walks each segment whole), to test that walk with a shading that has a
    reference."""
    integrator = mi.load_dict({"type": "dvr", "quadrature": "split", "jitter": False, "termination": 1.0, **params})
    integrator.rule.whole_segments = integrator.rule.node_shading = False
    return integrator


def error_text(exc):
    """All messages along an exception's cause/context chain (mi.render wraps the real error
    from inside the integrator in a generic 'custom differentiable operation' RuntimeError)."""
    parts, seen = [], set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        parts.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return "\n".join(parts)


def dask_cli_cluster(folder, workers=2, processes=None):
    """A Dask cluster started as users start one: `dask scheduler` and ``workers`` `dask worker`
    processes (one thread each) on 127.0.0.1; yields the scheduler's address, stops them after
    (``processes``: a list that gets the `dask worker` processes, for a test that kills one):
    :func:`dvr_mi.validation.bench.viewer_bricks.cli_cluster`."""
    from dvr_mi.validation.bench.viewer_bricks import cli_cluster
    return cli_cluster(folder, workers, processes=processes)


def write_ct_series(folder, every=2, slices=range(0, 108, 3), tilt=np.radians(20)):
    """The real CT head (InVesalius' Cranium.inv3) written as a single-frame CT series through
    pydicom: uint16 with RescaleIntercept -1024 (so the Hounsfield units come back exactly),
    rotated about the patient's z axis by ``tilt``, files in a shuffled order and named
    without numbers. Returns (HU array (Z, Y, X), spacing (x, y, z), origin, direction), LPS."""
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid
    from dvr_mi.volumes.files import load_volume
    head = load_volume(CT_HEAD)
    hu = head.array[list(slices), ::every, ::every]
    dx = head.voxel_size[0] * every
    dz = head.voxel_size[2] * (slices[1] - slices[0])
    c, s = np.cos(tilt), np.sin(tilt)
    row, col, normal = np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])
    origin = np.array([-120.0, 95.0, -310.0])
    series, study = generate_uid(), generate_uid()
    names = [f"img{random.Random(k).getrandbits(32):08x}" for k in range(len(hu))]
    for k in random.Random(1).sample(range(len(hu)), len(hu)):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID = CTImageStorage, generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(names[k], {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
        ds.Modality, ds.SeriesInstanceUID, ds.StudyInstanceUID = "CT", series, study
        ds.SeriesDescription = "Cranium.inv3 written as DICOM"
        ds.Rows, ds.Columns = hu.shape[1:]
        ds.PixelSpacing = [f"{dx:.6f}", f"{dx:.6f}"]
        ds.SliceThickness = "1.0"                   # a thickness, not the step: the reader must not use it
        ds.ImageOrientationPatient = [f"{v:.6f}" for v in (*row, *col)]
        ds.ImagePositionPatient = [f"{v:.4f}" for v in origin + k * dz * normal]
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.RescaleIntercept, ds.RescaleSlope, ds.RescaleType = "-1024", "1", "HU"
        ds.PixelData = (hu[k] + 1024).astype(np.uint16).tobytes()
        pydicom.dcmwrite(os.path.join(folder, names[k]), ds, enforce_file_format=True)
    direction = np.stack([np.round(row, 6), np.round(col, 6), normal], axis=1)
    return hu, (dx, dx, dz), origin, direction


#: Modules whose tests are long and independent (each validator study, each README run): spread
#: over pytest-xdist's workers one test at a time, and started first. Every other module runs
#: whole on one worker, so that its module fixtures (a Dask cluster, written files) are made once.
SPREAD = ("test_validation_studies", "test_readme")


def pytest_collection_modifyitems(config, items):
    """``make test`` runs ``pytest -n 3 --dist loadgroup``: each module a group (:data:`SPREAD`
    aside), the spread tests first (they set the suite's length on two cores)."""
    for item in items:
        name = item.module.__name__
        if name not in SPREAD:
            item.add_marker(pytest.mark.xdist_group(name))
    items.sort(key=lambda item: item.module.__name__ not in SPREAD)
