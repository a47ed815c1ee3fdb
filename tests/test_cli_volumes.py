"""``dvr-mi render VOLUME --preset NAME`` and ``dvr-mi info VOLUME`` on files that no one here wrote
(scanner files from pydicom's and nibabel's wheels, ITK's examples, the CT head and the MRI), on
files written from the real heads through the formats' writers, and on bad files."""
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import mitsuba as mi

from conftest import (CT_HEAD, ITK_DATA, MRI_HEAD, NIBABEL_DICOM, PYDICOM_FILES, float32_rtol, package_file,
                      write_ct_series)
from dvr_mi.cli import main

ITK_FILES = ["BrainProtonDensity3Slices.mha", "BrainProtonDensitySliceShifted13x17yDirectionPlus30.mhd",
             "BrainT1SliceBorder20DirectionPlus30.nhdr", "KmeansTest_T1UCharRaw.nii.gz"]
PYDICOM = ["CT_small.dcm", "MR_small.dcm", "rtdose.dcm", "MR_small_jp2klossless.dcm", "JPEG2000.dcm"]


def real_files():
    return ([package_file(*PYDICOM_FILES, f) for f in PYDICOM] + [os.path.join(ITK_DATA, f) for f in ITK_FILES]
            + [CT_HEAD, MRI_HEAD])


@pytest.fixture(scope="module")
def written_files(tmp_path_factory):
    """A CT DICOM series (pydicom), a 3-D NRRD (pynrrd) and a .vti (VTK) written from the real heads."""
    import nrrd
    from dvr_mi.volumes.files import load_volume
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
    root = tmp_path_factory.mktemp("written")
    series = root / "ct_series"
    series.mkdir()
    write_ct_series(str(series))
    mri = load_volume(MRI_HEAD)
    nrrd.write(str(root / "mri.nrrd"), mri.array[::2, ::2, ::2].copy(), {"space": "left-posterior-superior",
               "space directions": np.diag([-2.0, -2.0, 2.0]), "space origin": [90.0, 125.0, -71.0]},
               index_order="C")
    ct = load_volume(CT_HEAD)
    image = vtkImageData()
    image.SetDimensions(*ct.resolution)
    image.SetSpacing(*ct.voxel_size)
    image.GetPointData().SetScalars(numpy_to_vtk(ct.array.reshape(-1), deep=True))
    writer = vtkXMLImageDataWriter()
    writer.SetFileName(str(root / "ct.vti"))
    writer.SetInputData(image)
    assert writer.Write() == 1
    return [str(series), str(root / "mri.nrrd"), str(root / "ct.vti")]


def render_stats(path):
    """(share of pixels that differ from the background, share with a saturated channel) of a PNG."""
    img = np.array(mi.Bitmap(str(path)), dtype=np.int64)[..., :3]
    background = np.median(np.r_[img[0], img[-1], img[:, 0], img[:, -1]], axis=0)   # the image's border
    shown = np.abs(img - background).max(axis=-1) > 12
    return shown.mean(), (img >= 254).any(axis=-1).mean()


def render(volume, out, *extra):
    return main(["render", volume, "-o", str(out), "-D", "res=48", "-D", "spp=1", *extra])


@pytest.mark.needs_data(ITK_DATA)
@pytest.mark.needs_data(CT_HEAD)
@pytest.mark.needs_data(MRI_HEAD)
def test_every_test_file_renders_with_auto(tmp_path, written_files, capsys):
    for k, volume in enumerate(real_files() + written_files):
        out = tmp_path / f"{k}.png"
        assert render(volume, out) == 0, volume
        shown, saturated = render_stats(out)
        assert shown > 0.02 and saturated < 0.01, (volume, shown, saturated)


@pytest.mark.needs_data(CT_HEAD)
def test_ct_presets_render_the_ct_head_in_its_tissues(tmp_path):
    shares = {}
    for preset in ("ct-bone", "ct-soft-tissue", "ct-lung", "ct-skin", "auto"):
        render(CT_HEAD, tmp_path / f"{preset}.png", "--preset", preset)
        shares[preset], saturated = render_stats(tmp_path / f"{preset}.png")
        assert saturated < 0.01, preset
    assert min(shares.values()) > 0.05
    assert shares["ct-bone"] < shares["ct-skin"]             # the skull lies inside the skin


@pytest.mark.needs_data(CT_HEAD)
@pytest.mark.needs_data(MRI_HEAD)
def test_a_dicom_series_and_an_mri_with_their_presets(tmp_path, written_files):
    for volume, preset in ((written_files[0], "ct-bone"), (MRI_HEAD, "mr-default"), (written_files[1], "mr-default")):
        assert render(volume, tmp_path / "x.png", "--preset", preset) == 0
        shown, saturated = render_stats(tmp_path / "x.png")
        assert shown > 0.02 and saturated < 0.01, (volume, preset, shown, saturated)


@pytest.mark.needs_data(ITK_DATA)
def test_bricks_of_a_rotated_volume_are_refused_naming_the_volume(tmp_path):
    volume = os.path.join(ITK_DATA, "BrainProtonDensitySliceBorder20DirectionPlus30.nhdr")
    with pytest.raises(SystemExit) as e:
        render(volume, tmp_path / "x.png", "--bricks", "2", "--workers", "1")
    assert f"{volume} (in its scene)" in str(e.value) and "needs an axis-aligned placement" in str(e.value)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.needs_data(CT_HEAD)
def test_saved_scene_renders_again_and_places_the_file(tmp_path, written_files):
    series = written_files[0]
    xml = tmp_path / "scene" / "ct.xml"                      # its folder is made
    with pytest.raises(SystemExit, match="--save-scene '.*ct.txt': a scene file ends in .xml"):
        render(series, tmp_path / "a.exr", "--save-scene", str(tmp_path / "ct.txt"))
    assert render(series, tmp_path / "a.exr", "--preset", "auto", "--save-scene", str(xml)) == 0
    assert (tmp_path / "scene" / "ct.tf.json").is_file()
    assert main(["render", str(xml), "-o", str(tmp_path / "b.exr"), "-D", "res=48", "-D", "spp=1"]) == 0
    a, b = (np.array(mi.Bitmap(str(tmp_path / n))) for n in ("a.exr", "b.exr"))
    np.testing.assert_array_equal(a, b)
    scene = mi.load_file(str(xml), res=8, spp=1)
    medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
    from dvr_mi.volumes.files import load_volume
    corners = load_volume(series).world_corners()
    bbox = medium.bbox()
    np.testing.assert_allclose([bbox.min, bbox.max], [corners.min(0), corners.max(0)], atol=1e-3)


def test_volume_render_from_another_folder(tmp_path):
    f = package_file(*PYDICOM_FILES, "CT_small.dcm")
    shutil.copy(f, tmp_path / "slice.dcm")
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", "slice.dcm", "-o", "out.png", "--preset",
                        "ct-soft-tissue", "-D", "res=32", "-D", "spp=1"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out.png").is_file() and render_stats(str(tmp_path / "out.png"))[0] > 0.02


def test_info_prints_shape_spacing_units_range_and_histogram(capsys):
    assert main(["info", package_file(*PYDICOM_FILES, "CT_small.dcm"), "--bins", "8"]) == 0
    text = capsys.readouterr().out
    for expected in ("voxels      128 x 128 x 1", "spacing     0.661468, 0.661468, 5", "units       HU",
                     "min -896,", "max 1167,", "histogram   (8 bins)", "placed      by the file"):
        assert expected in text, expected
    assert len([ln for ln in text.splitlines() if ln.startswith(" ") and ln.endswith("%")]) == 8
    with pytest.raises(SystemExit, match=r"--bins must lie in \[1, 1000\], got 0"):
        main(["info", package_file(*PYDICOM_FILES, "CT_small.dcm"), "--bins", "0"])
    with pytest.raises(SystemExit, match="volume file 'nowhere.nrrd' not found"):
        main(["info", "nowhere.nrrd"])


@pytest.mark.needs_data(ITK_DATA)
@pytest.mark.needs_data(CT_HEAD)
def test_bad_files_one_line_error_no_output(tmp_path, written_files):
    shutil.copy(os.path.join(ITK_DATA, "BrainProtonDensity3Slices.mha"), tmp_path / "lost.mha")
    gap = tmp_path / "gap"
    shutil.copytree(written_files[0], gap)
    import pydicom
    names = sorted(os.listdir(gap), key=lambda f: float(pydicom.dcmread(gap / f).ImagePositionPatient[2]))
    os.remove(gap / names[5])
    mixed = tmp_path / "mixed"
    shutil.copytree(written_files[0], mixed)
    shutil.copy(package_file(*PYDICOM_FILES, "CT_small.dcm"), mixed / "x.dcm")
    with pytest.raises(SystemExit, match="unknown preset 'ct-liver'; presets: ct-bone, ct-lung, "):
        render(CT_HEAD, tmp_path / "bad.png", "--preset", "ct-liver")
    cases = [(package_file(*PYDICOM_FILES, "MR_truncated.dcm"), "less than expected"),
             (str(tmp_path / "lost.mha"), "is missing"),
             (package_file(*PYDICOM_FILES, "MR_small_jpeg_ls_lossless.dcm"), "compressed as JPEG-LS"),
             (str(gap), "slice spacing is not uniform"),
             (str(mixed), "holds 2 DICOM series"),
             # nibabel's scanner files with blanked pixels: nothing to show, said
             (package_file(*NIBABEL_DICOM, "siemens_dwi_1000.dcm.gz"), r"holds one value \(0\) in every voxel"),
             (package_file(*NIBABEL_DICOM, "decimal_rescale.dcm"), r"holds one value \(-4096\) in every voxel")]
    for k, (volume, problem) in enumerate(cases):
        out = tmp_path / f"bad{k}.png"
        with pytest.raises(SystemExit) as e:
            render(volume, out)
        message = str(e.value)
        assert message.startswith(f"dvr-mi: volume file '{volume}") and "\n" not in message, message
        assert pytest.importorskip("re").search(problem, message), message
        assert not out.exists() and not list(tmp_path.glob(f"bad{k}*"))


@pytest.mark.needs_data(CT_HEAD)
def test_a_series_chosen_from_a_mixed_folder_renders_whole_and_in_bricks(tmp_path):
    import pydicom
    """An upright series (its LPS axes flip x and y in RAS: bricks take flips) and a CT slice in one folder."""
    alone, mixed = tmp_path / "alone", tmp_path / "mixed"
    alone.mkdir()
    write_ct_series(str(alone), slices=range(0, 108, 6), tilt=0.0)
    shutil.copytree(alone, mixed)
    shutil.copy(package_file(*PYDICOM_FILES, "CT_small.dcm"), mixed / "x.dcm")
    uid = str(pydicom.dcmread(os.path.join(alone, os.listdir(alone)[0])).SeriesInstanceUID)
    assert render(str(mixed), tmp_path / "one.exr", "--series", uid, "--preset", "ct-bone") == 0
    assert render(str(mixed), tmp_path / "bricks.exr", "--series", uid, "--preset", "ct-bone", "--bricks", "3",
                  "--workers", "1") == 0
    assert render(str(alone), tmp_path / "alone.exr", "--preset", "ct-bone") == 0
    assert render(str(alone), tmp_path / "exact.exr", "--preset", "ct-bone", "-D", "termination=1") == 0
    one, bricks, alone, exact = (np.array(mi.Bitmap(str(tmp_path / f"{n}.exr")))
                                 for n in ("one", "bricks", "alone", "exact"))
    np.testing.assert_array_equal(one, alone)
    # no early stop in bricks; the same samples in another grouping (measured 1.2e-5): float32's
    # bound of the longest chord, 383 mm of 245 x 245 x 162 mm in half-voxel steps of 0.957 mm
    assert np.abs(bricks - exact).max() <= float32_rtol(400)



def test_cli_frame_component_and_their_errors(tmp_path):
    """``--frame`` picks a 4-D file's volume (its scene keeps the choice); without it, or out of
    range, or on a scene, one line names what to give."""
    from test_volume_io import frames_nifti
    p = str(tmp_path / "t.nii.gz")
    frames_nifti(p)

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "dvr_mi.cli", *args], capture_output=True, text=True,
                              timeout=300, cwd=tmp_path)
    r = cli("render", p, "-o", "t.png", "-D", "res=16", "-D", "spp=1")
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "choose one with frame 0..2 (dvr-mi --frame" in r.stderr
    r = cli("render", p, "-o", "t.png", "-D", "res=16", "-D", "spp=1", "--frame", "2", "--save-scene", "t.xml")
    assert r.returncode == 0, r.stderr
    assert '<integer name="frame" value="2"/>' in (tmp_path / "t.xml").read_text()
    r = cli("render", p, "-o", "t.png", "--frame", "5")
    assert r.returncode == 1 and "frame 5 is out of range: it holds 3 frames" in r.stderr
    r = cli("info", p, "--frame", "1")
    assert r.returncode == 0 and "100" in r.stdout, r.stdout
    r = cli("render", os.path.join(os.path.dirname(__file__), "..", "scenes", "demo.xml"), "-o", "t.png",
            "--component", "0")
    assert r.returncode != 0 and "--component and --save-scene apply to a volume file" in r.stderr
    assert sorted(os.listdir(tmp_path)) == ["t.nii.gz", "t.png", "t.tf.json", "t.xml"]


@pytest.mark.needs_data(MRI_HEAD)
@pytest.mark.needs_data(CT_HEAD)
def test_a_ct_preset_on_data_not_in_hounsfield_units_warns_once(tmp_path):
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", MRI_HEAD, "-o", str(tmp_path / "m.png"),
                        "--preset", "ct-bone", "-D", "res=16", "-D", "spp=1"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    warned = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warned) == 1 and "Hounsfield" in warned[0] and "--preset auto" in warned[0], r.stderr
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", CT_HEAD, "-o", str(tmp_path / "c.png"),
                        "--preset", "ct-bone", "-D", "res=16", "-D", "spp=1"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


def test_the_smaller_messages_a_newcomer_meets(tmp_path):
    """A folder of DICOM files without images says so (not "no DICOM files"); one slice renders
    with a note that it is a slab; a CUDA variant on a machine without CUDA is one plain line."""
    import drjit as dr
    folder = tmp_path / "plans"
    folder.mkdir()
    for f in ("rtplan.dcm", "reportsi.dcm"):                 # a treatment plan, a structured report
        shutil.copy(package_file(*PYDICOM_FILES, f), folder / f)

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", *args, "-D", "res=16", "-D", "spp=1"],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path)
    r = cli(str(folder), "-o", "x.png")
    assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr
    assert "its 2 DICOM file(s) hold no image (modality RTPLAN, SR" in r.stderr, r.stderr
    shutil.copy(package_file(*PYDICOM_FILES, "CT_small.dcm"), tmp_path / "slice.dcm")
    r = cli("slice.dcm", "-o", "slice.png")
    assert r.returncode == 0 and "note: slice.dcm is one slice (a 2-D image of 128x128 pixels)" in r.stderr, r.stderr
    if not dr.has_backend(dr.JitBackend.CUDA):
        r = cli(os.path.join(os.path.dirname(__file__), "..", "scenes", "demo.xml"), "-o", "c.png",
                "--variant", "cuda_ad_rgb")
        assert r.returncode == 1 and r.stderr.strip() == (
            "dvr-mi: --variant cuda_ad_rgb: Dr.Jit finds no CUDA driver or GPU on this machine; use an LLVM variant "
            "(llvm_ad_rgb, llvm_ad_mono, llvm_ad_spectral), which runs on the CPU"), r.stderr
    assert sorted(os.listdir(tmp_path)) == ["plans", "slice.dcm", "slice.png"]


def test_a_nifti_reader_warning_does_not_precede_the_error(tmp_path):
    """nibabel warns about odd headers (here an extension whose size is not a multiple of 16
    bytes) before our error (the file holds 2 frames): the user sees our one line only."""
    import struct
    import nibabel
    img = nibabel.Nifti1Image(np.zeros((3, 4, 5, 2), np.float32), np.eye(4))
    img.header.extensions.append(nibabel.nifti1.Nifti1Extension("comment", b"a comment of twenty bytes"))
    nibabel.save(img, str(tmp_path / "odd.nii"))
    raw = bytearray((tmp_path / "odd.nii").read_bytes())
    esize = struct.unpack("<i", raw[352:356])[0]                 # the first extension's size field
    raw[352:356] = struct.pack("<i", esize - 8)
    (tmp_path / "odd.nii").write_bytes(bytes(raw))
    with pytest.warns(UserWarning, match="Extension size is not a multiple of 16"):
        nibabel.load(str(tmp_path / "odd.nii"))
    r = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "info", "odd.nii"], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and "2 frames" in r.stderr, r.stderr
