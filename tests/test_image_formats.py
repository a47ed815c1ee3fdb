"""NRRD, MetaImage and VTK image data (dvr_mi.volumes.formats): ITK's own example files (Debian
insighttoolkit5-examples), and 3-D files that the tests write from the real MRI and CT head through
each format's reference writer (pynrrd, VTK; no package ships a real 3-D NRRD or .vti), read back
and checked against an independent reader (SimpleITK) or the writer's own numbers."""
import os
import shutil

import numpy as np
import pytest

from conftest import CT_HEAD, ITK_DATA, MRI_HEAD
from dvr_mi.volumes.files import VolumeFileError, load_volume

LPS = np.diag([-1.0, -1.0, 1.0])


def itk(name):
    return os.path.join(ITK_DATA, name)


def refused_when_cut(path, short, part):
    """The first 1/``part`` of ``path`` copied to ``short`` is refused in one line naming it."""
    with open(path, "rb") as f:
        data = f.read()
    with open(short, "wb") as f:
        f.write(data[:len(data) // part])
    with pytest.raises(VolumeFileError, match=f"volume file '{short}'") as e:
        load_volume(short)
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.needs_data(ITK_DATA)
def test_metaimage_3d_with_raw_data_file():
    v = load_volume(itk("BrainProtonDensity3Slices.mha"))
    raw = np.fromfile(itk("BrainProtonDensity3Slices.raw"), np.uint8).reshape(3, 217, 181)   # the header's DimSize
    np.testing.assert_array_equal(v.array, raw)
    assert v.resolution == (181, 217, 3) and v.voxel_size == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(np.ptp(v.world_corners(), axis=0), [181, 217, 3])


@pytest.mark.needs_data(ITK_DATA)
def test_compressed_metaimage_and_raw_nrrd_of_one_rotated_image_agree():
    """ITK wrote the same image, rotated by +30 degrees, as MetaImage (zlib .zraw, through
    SimpleITK) and as NRRD (.raw, through pynrrd): the same voxels; the same frame up to
    MetaImage's LPS axes (this NRRD names no space, so its axes are taken as they are)."""
    name = "BrainProtonDensitySliceShifted13x17yDirectionPlus30"
    mha, nrrd = load_volume(itk(name + ".mhd")), load_volume(itk(name + ".nhdr"))
    np.testing.assert_array_equal(mha.array, nrrd.array)
    assert mha.resolution == (221, 257, 1)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(nrrd.direction[:2, :2], [[c, -s], [s, c]], atol=1e-6)   # the header's vectors
    np.testing.assert_allclose(mha.direction, LPS @ nrrd.direction, atol=1e-6)
    np.testing.assert_allclose(mha.origin, LPS @ np.array(nrrd.origin), atol=1e-9)


@pytest.mark.needs_data(ITK_DATA)
def test_bad_metaimage_and_nrrd_files(tmp_path):
    shutil.copy(itk("BrainProtonDensity3Slices.mha"), tmp_path / "lost.mha")        # header without its raw
    shutil.copy(itk("BrainProtonDensitySliceBorder20.nhdr"), tmp_path / "lost.nhdr")
    shutil.copy(itk("BrainProtonDensity3Slices.mha"), tmp_path / "short.mha")
    with open(itk("BrainProtonDensity3Slices.raw"), "rb") as f:
        (tmp_path / "BrainProtonDensity3Slices.raw").write_bytes(f.read()[:50000])
    os.rename(tmp_path / "BrainProtonDensity3Slices.raw", tmp_path / "short.raw")
    (tmp_path / "short.mha").write_text((tmp_path / "short.mha").read_text().replace(
        "BrainProtonDensity3Slices.raw", "short.raw"))
    hexed = tmp_path / "hex.nhdr"
    hexed.write_text(open(itk("BrainProtonDensitySliceBorder20.nhdr")).read().replace("encoding: raw", "encoding: hex")
                     .replace("data file: ", f"data file: {ITK_DATA}/"))
    cases = [("lost.mha", "the data file 'BrainProtonDensity3Slices.raw' named by ElementDataFile is missing"),
             ("lost.nhdr", "the data file '.*BrainProtonDensitySliceBorder20.raw' it names is missing"),
             ("short.mha", "truncated: its data file 'short.raw' holds 50000 bytes, DimSize 181 217 3 .* needs 117831"),
             ("hex.nhdr", "unsupported NRRD encoding 'hex'")]
    for name, problem in cases:
        with pytest.raises(VolumeFileError, match=problem) as e:
            load_volume(str(tmp_path / name))
        assert str(tmp_path / name) in str(e.value) and "\n" not in str(e.value)


@pytest.fixture(scope="module")
def mri_nrrd(tmp_path_factory):
    """The MRI written as a gzip NRRD in LPS through pynrrd, its frame the NIfTI's (RAS) turned to LPS."""
    import nrrd
    mri = load_volume(MRI_HEAD)
    rotation = np.array([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
    lin = LPS @ rotation @ np.diag(mri.voxel_size)
    path = str(tmp_path_factory.mktemp("nrrd") / "mri.nrrd")
    nrrd.write(path, mri.array, {"space": "left-posterior-superior", "space directions": lin.T,
                                 "space origin": LPS @ np.array([10.0, -20.0, 30.0]), "encoding": "gzip",
                                 "kinds": ["domain"] * 3}, index_order="C", compression_level=1)
    return path, mri, rotation


@pytest.mark.needs_data(MRI_HEAD)
def test_nrrd_written_from_the_mri_reads_back_in_ras_as_simpleitk_places_it(mri_nrrd):
    import SimpleITK as sitk
    path, mri, rotation = mri_nrrd
    v = load_volume(path)
    np.testing.assert_array_equal(v.array, mri.array)
    np.testing.assert_allclose(v.voxel_size, mri.voxel_size, rtol=1e-9)
    np.testing.assert_allclose(v.direction, rotation, atol=1e-12)
    np.testing.assert_allclose(v.origin, [10, -20, 30], atol=1e-9)
    image = sitk.ReadImage(path)
    np.testing.assert_allclose(v.origin, LPS @ np.array(image.GetOrigin()), atol=1e-6)
    np.testing.assert_allclose(v.direction, LPS @ np.array(image.GetDirection()).reshape(3, 3), atol=1e-6)
    np.testing.assert_allclose(v.voxel_size, image.GetSpacing(), rtol=1e-9)
    print(refused_when_cut(path, path.replace("mri.nrrd", "short.nrrd"), 2))


@pytest.fixture(scope="module")
def ct_vti(tmp_path_factory):
    """The CT head written as VTK XML image data (zlib-compressed, with a direction matrix) by VTK's writer."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
    ct = load_volume(CT_HEAD)
    image = vtkImageData()
    image.SetDimensions(*ct.resolution)
    image.SetSpacing(*ct.voxel_size)
    image.SetOrigin(5.0, -7.0, 11.0)
    image.SetDirectionMatrix(0, 0, 1, 1, 0, 0, 0, 1, 0)           # x -> world y, y -> z, z -> x
    scalars = numpy_to_vtk(ct.array.reshape(-1), deep=True)
    scalars.SetName("HU")
    image.GetPointData().SetScalars(scalars)
    path = str(tmp_path_factory.mktemp("vti") / "ct.vti")
    writer = vtkXMLImageDataWriter()
    writer.SetFileName(path)
    writer.SetInputData(image)
    writer.SetCompressorTypeToZLib()
    assert writer.Write() == 1
    return path, ct


@pytest.mark.needs_data(CT_HEAD)
def test_vti_written_from_the_ct_head(ct_vti, tmp_path):
    path, ct = ct_vti
    v = load_volume(path)
    np.testing.assert_array_equal(v.array, ct.array)
    np.testing.assert_allclose(v.voxel_size, ct.voxel_size, rtol=1e-6)
    np.testing.assert_allclose(v.origin, [5, -7, 11])
    np.testing.assert_allclose(v.direction, [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    extent = np.array(ct.resolution) * np.array(ct.voxel_size)
    np.testing.assert_allclose(np.ptp(v.world_corners(), axis=0), extent[[2, 0, 1]], rtol=1e-6)
    print(refused_when_cut(path, str(tmp_path / "short.vti"), 3))
