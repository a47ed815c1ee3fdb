"""DICOM volumes (dvr_mi.volumes.dicom): scanner files from pydicom's and nibabel's wheels, and a CT
series that the test writes from the real CT head through pydicom (no package ships a real
multi-slice CT series), checked against SimpleITK's reader (ITK and GDCM: an independent one)."""
import os
import shutil

import numpy as np
import pytest

from conftest import CT_HEAD, NIBABEL_DICOM, PYDICOM_FILES, package_file, write_ct_series
from dvr_mi.volumes.dicom import load_dicom
from dvr_mi.volumes.files import VolumeFileError, load_volume

RAS = np.diag([-1.0, -1.0, 1.0])        # LPS <-> RAS


def pydicom_file(name):
    return package_file(*PYDICOM_FILES, name)


def nibabel_file(name):
    return package_file(*NIBABEL_DICOM, name)


def test_ct_slice_in_hounsfield_units_and_patient_place():
    import pydicom
    f = pydicom_file("CT_small.dcm")
    ds = pydicom.dcmread(f)
    v = load_volume(f)
    hu = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
    assert v.units == "HU" and v.resolution == (128, 128, 1)
    np.testing.assert_array_equal(v.array[0], hu.astype(np.float32))
    assert (v.array.min(), v.array.max()) == (-896.0, 1167.0)          # air is -1000 HU, bone above 700
    np.testing.assert_allclose(v.origin, RAS @ np.array(ds.ImagePositionPatient, float), atol=1e-9)
    np.testing.assert_allclose(v.voxel_size[:2], [float(ds.PixelSpacing[1]), float(ds.PixelSpacing[0])])
    np.testing.assert_allclose(v.direction[:, 0], RAS @ np.array(ds.ImageOrientationPatient[:3], float))


def test_rt_dose_frames_at_their_offsets_scaled_to_gray():
    import pydicom
    f = pydicom_file("rtdose.dcm")
    ds = pydicom.dcmread(f)
    v = load_volume(f)
    assert v.resolution == (10, 10, 15)
    offsets = np.array(ds.GridFrameOffsetVector, float)
    np.testing.assert_allclose(v.voxel_size, [10, 10, abs(offsets[1] - offsets[0])])
    np.testing.assert_allclose(v.array, ds.pixel_array * float(ds.DoseGridScaling), rtol=1e-6)
    corners = v.world_corners()
    np.testing.assert_allclose(np.ptp(corners, axis=0), [100, 100, 15 * abs(offsets[1] - offsets[0])])


def test_siemens_mosaic_and_philips_multiframe_geometry():
    """nibabel's files hold the scanners' headers with blanked pixels: the geometry is asserted
    against the header's own numbers, and the blank data is refused by name for rendering."""
    import gzip
    import io

    import pydicom
    mosaic = nibabel_file("siemens_dwi_1000.dcm.gz")
    ds = pydicom.dcmread(io.BytesIO(gzip.open(mosaic).read()), stop_before_pixels=True)
    v = load_volume(mosaic)
    assert v.resolution == (128, 128, 48)           # a 896^2 mosaic of 7 x 7 tiles, 48 of them slices
    pixel = float(ds.PixelSpacing[0])
    np.testing.assert_allclose(sorted(v.voxel_size), sorted([pixel, pixel, float(ds.SpacingBetweenSlices)]), rtol=1e-6)
    cosines = RAS @ np.array(ds.ImageOrientationPatient, float).reshape(2, 3).T
    normal = np.cross(cosines[:, 0], cosines[:, 1])
    assert min(abs(v.direction[:, 2] @ normal), 1) > 0.9999           # slices stacked along the normal
    assert abs(abs(np.linalg.det(v.direction)) - 1) < 1e-9
    philips = load_volume(nibabel_file("philips_mprage.dcm.gz"))
    assert philips.resolution == (256, 256, 176)
    np.testing.assert_allclose(philips.voxel_size, [1, 1, 1], rtol=1e-4)     # z from the frame positions
    assert abs(abs(np.linalg.det(philips.direction)) - 1) < 1e-6


@pytest.fixture(scope="module")
def ct_series(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ct_series")
    return str(folder), write_ct_series(str(folder))


@pytest.mark.needs_data(CT_HEAD)
def test_written_ct_series_sorted_exact_and_placed_as_simpleitk_reads_it(ct_series):
    import SimpleITK as sitk
    folder, (hu, spacing, origin, direction) = ct_series
    v = load_volume(folder)
    np.testing.assert_array_equal(v.array, hu)                        # sorted by position, exact HU
    assert v.units == "HU" and (v.array.min(), v.array.max()) == (hu.min(), hu.max()) and hu.min() == -1024.0
    np.testing.assert_allclose(v.voxel_size, spacing, rtol=1e-5)     # z from the positions, not SliceThickness
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(sitk.ImageSeriesReader.GetGDCMSeriesFileNames(folder))
    image = reader.Execute()
    np.testing.assert_array_equal(sitk.GetArrayViewFromImage(image).astype(np.float32), hu)
    np.testing.assert_allclose(v.origin, RAS @ np.array(image.GetOrigin()), atol=1e-3)
    np.testing.assert_allclose(v.voxel_size, image.GetSpacing(), rtol=1e-4)
    np.testing.assert_allclose(v.direction, RAS @ np.array(image.GetDirection()).reshape(3, 3), atol=1e-5)
    extent = np.array(v.resolution) * np.array(spacing)              # the box's edges, rotated by the tilt
    edges = v.world_corners()[[1, 2, 4]] - v.world_corners()[0]
    np.testing.assert_allclose(np.linalg.norm(edges, axis=1), extent, rtol=1e-5)
    np.testing.assert_allclose(edges / extent[:, None], (RAS @ direction).T, atol=1e-5)


@pytest.mark.needs_data(CT_HEAD)
def test_a_series_is_read_into_one_float32_volume(ct_series):
    """Slices are decoded one at a time into the volume: the peak of Python's allocations while
    reading is the float32 volume, the headers and a few slices, not two volumes."""
    import tracemalloc
    folder, (hu, _, _, _) = ct_series
    tracemalloc.start()
    v = load_volume(folder)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert v.array.nbytes == hu.nbytes and peak < 1.5 * hu.nbytes, peak / hu.nbytes   # measured 1.36: 36 headers


@pytest.mark.needs_data(CT_HEAD)
def test_series_refusals_name_the_problem(ct_series, tmp_path):
    import pydicom
    folder, _ = ct_series
    files = sorted(os.listdir(folder))
    gap = tmp_path / "gap"
    shutil.copytree(folder, gap)
    by_z = sorted(files, key=lambda f: float(pydicom.dcmread(os.path.join(folder, f)).ImagePositionPatient[2]))
    os.remove(gap / by_z[10])                                         # a slice missing
    with pytest.raises(VolumeFileError, match=r"slice spacing is not uniform: 4.5 to 9 mm .*a slice may be missing"):
        load_volume(str(gap))
    mixed = tmp_path / "mixed"
    shutil.copytree(folder, mixed)
    shutil.copy(pydicom_file("CT_small.dcm"), mixed / "other.dcm")
    with pytest.raises(VolumeFileError, match=r"holds 2 DICOM series; choose one by its SeriesInstanceUID "
                                              r"\(tfmedium 'series', dvr-mi --series\): .*Cranium.inv3 written as DICOM"
                                              r".*1 file\(s\), CT"):
        load_volume(str(mixed))
    uid = str(pydicom.dcmread(os.path.join(folder, files[0])).SeriesInstanceUID)
    np.testing.assert_array_equal(load_volume(str(mixed), series=uid).array, load_volume(folder).array)
    with pytest.raises(VolumeFileError, match="no DICOM series 1.2.3 in it; it holds: "):
        load_volume(str(mixed), series="1.2.3")
    twice = tmp_path / "twice"
    shutil.copytree(folder, twice)
    ds = pydicom.dcmread(os.path.join(folder, files[0]))
    ds.SOPInstanceUID = pydicom.uid.generate_uid()
    ds.save_as(twice / "echo2")
    with pytest.raises(VolumeFileError, match="lie at the same position"):
        load_volume(str(twice))
    listed = load_dicom([os.path.join(folder, f) for f in by_z[:5]])  # a list of files: the same reader
    assert listed.resolution[2] == 5


def test_bad_dicom_files_one_line_each():
    cases = [(pydicom_file("MR_truncated.dcm"), "pixel data could not be read .*less than expected"),
             (pydicom_file("MR_small_jpeg_ls_lossless.dcm"),
              r"compressed as JPEG-LS Lossless .*no installed pydicom decoder reads \(pip install"),
             (nibabel_file("0.dcm"), "the Siemens mosaic could not be unpacked")]
    for f, problem in cases:
        with pytest.raises(VolumeFileError) as e:
            load_volume(f)
        assert f in str(e.value) and "\n" not in str(e.value)
        assert e.match(problem)


@pytest.mark.needs_data(CT_HEAD)
def test_a_region_of_a_series_decodes_only_its_slices(ct_series, monkeypatch):
    """What a brick reads of a series: the geometry from the headers, then only the slices of its
    region (a brick's worker never holds the whole series)."""
    import dvr_mi.volumes.dicom as dicom
    from dvr_mi.volumes.files import region_reader, volume_header
    folder, (hu, _, _, _) = ct_series
    decoded = []
    pixels = dicom._pixels
    monkeypatch.setattr(dicom, "_pixels", lambda ds, f: decoded.append(f) or pixels(ds, f))
    header, read = region_reader(folder)
    whole = load_volume(folder)
    for h in (header, volume_header(folder)):
        assert (h.resolution, h.bbox_min, h.bbox_max, h.units) == (whole.resolution, whole.bbox_min, whole.bbox_max, "HU")
        np.testing.assert_array_equal(h.frame, whole.frame)
    decoded.clear()
    np.testing.assert_array_equal(read((10, 20, 5), (70, 90, 12)), hu[5:12, 20:90, 10:70])
    assert len(decoded) == 7                                       # slices 5..11 only
