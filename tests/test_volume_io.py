"""Volume files: each format loads with its physical extent; bad files get clear errors."""
import io
import plistlib
import tarfile

import numpy as np
import pytest
import mitsuba as mi

from conftest import CT_HEAD, MRI_HEAD
from dvr_mi.marschner_lobb import marschner_lobb, marschner_lobb_gradient, marschner_lobb_grid
from dvr_mi.volume_io import VolumeFileError, load_volume


def ramp(shape=(3, 4, 5)):
    return np.arange(np.prod(shape), dtype=np.float32).reshape(shape)


def test_vol_roundtrip_keeps_bbox(tmp_path):
    a = ramp()
    p = str(tmp_path / "a.vol")
    mi.VolumeGrid(a).write(p)      # Mitsuba writes bbox [0, 1]^3
    v = load_volume(p)
    np.testing.assert_array_equal(v.array, a)
    assert v.resolution == (5, 4, 3) and v.bbox_min == (0, 0, 0) and v.bbox_max == (1, 1, 1)


def test_vol_truncated_and_bad_header(tmp_path):
    p = tmp_path / "a.vol"
    mi.VolumeGrid(ramp()).write(str(p))
    data = p.read_bytes()
    p.write_bytes(data[:-8])
    with pytest.raises(VolumeFileError, match=r"truncated, header says 5x4x3 = 60 voxels, file holds 58"):
        load_volume(str(p))
    p.write_bytes(b"VOX" + data[3:])
    with pytest.raises(VolumeFileError, match="not a Mitsuba .vol file"):
        load_volume(str(p))
    p.write_bytes(b"")
    with pytest.raises(VolumeFileError, match="bad header"):
        load_volume(str(p))


def test_vol_multichannel_refused(tmp_path):
    p = str(tmp_path / "rgb.vol")
    mi.VolumeGrid(np.ones((2, 2, 2, 3), np.float32)).write(p)
    with pytest.raises(VolumeFileError, match="has 3 channels; a scalar field needs 1"):
        load_volume(p)


def test_npy_is_centred_with_unit_voxels(tmp_path):
    p = str(tmp_path / "a.npy")
    np.save(p, ramp())
    v = load_volume(p)
    assert v.bbox_min == (-2.5, -2.0, -1.5) and v.bbox_max == (2.5, 2.0, 1.5)
    np.save(p, np.ones((2, 2)))
    with pytest.raises(VolumeFileError, match=r"expected a 3-D \(Z, Y, X\) array, got shape \[2, 2\]"):
        load_volume(p)


def test_nifti_spacing_and_axis_order(tmp_path):
    nib = pytest.importorskip("nibabel")
    a = np.random.default_rng(0).random((5, 4, 3)).astype(np.float32)    # NIfTI order (X, Y, Z)
    img = nib.Nifti1Image(a, np.diag([2.0, 3.0, 4.0, 1.0]))
    p = str(tmp_path / "a.nii.gz")
    nib.save(img, p)
    v = load_volume(p)
    assert v.resolution == (5, 4, 3)
    np.testing.assert_allclose(v.voxel_size, (2, 3, 4))
    np.testing.assert_array_equal(v.array[2, 1, 4], a[4, 1, 2])      # (Z, Y, X) <- (X, Y, Z)


def test_nifti_corrupt(tmp_path):
    p = tmp_path / "bad.nii.gz"
    p.write_bytes(b"\x1f\x8b garbage")
    with pytest.raises(VolumeFileError, match=r"could not be read"):
        load_volume(str(p))


def make_inv3(path, a, spacing, truncate=False):
    raw = a.astype(np.int16).tobytes()
    if truncate:
        raw = raw[:-10]
    meta = {"matrix": {"dtype": "int16", "filename": "matrix.dat", "shape": list(a.shape)},
            "spacing": list(spacing)}
    with tarfile.open(path, "w:gz") as tar:
        for name, blob in (("main.plist", plistlib.dumps(meta)), ("matrix.dat", raw)):
            info = tarfile.TarInfo(f"tmpdir/{name}")
            info.size = len(blob)
            tar.addfile(info, io.BytesIO(blob))


def test_inv3_synthetic(tmp_path):
    a = (ramp((2, 3, 4)) - 10).astype(np.int16)
    p = str(tmp_path / "head.inv3")
    make_inv3(p, a, (0.5, 0.5, 1.5))
    v = load_volume(p)
    np.testing.assert_array_equal(v.array, a.astype(np.float32))
    np.testing.assert_allclose(v.voxel_size, (0.5, 0.5, 1.5))
    make_inv3(p, a, (0.5, 0.5, 1.5), truncate=True)
    with pytest.raises(VolumeFileError, match="matrix truncated"):
        load_volume(p)


@pytest.mark.needs_data(CT_HEAD)
def test_real_ct_head():
    v = load_volume(CT_HEAD)
    assert v.resolution == (256, 256, 108)
    np.testing.assert_allclose(v.voxel_size, (0.9570312, 0.9570312, 1.5), rtol=1e-6)
    assert v.array.min() == -1024 and v.array.max() > 2000       # Hounsfield units: air, bone


@pytest.mark.needs_data(MRI_HEAD)
def test_real_mri_head():
    v = load_volume(MRI_HEAD)
    assert v.resolution == (181, 217, 181)
    np.testing.assert_allclose(v.voxel_size, (1, 1, 1))


def test_unknown_missing_and_generated():
    with pytest.raises(VolumeFileError, match=r"'x.raw': unknown extension; supported: .vol, .npy, .nii, .nii.gz, .inv3"):
        load_volume("x.raw")
    with pytest.raises(VolumeFileError, match=r"'nope.vol' not found"):
        load_volume("nope.vol")
    with pytest.raises(VolumeFileError, match=r"integer N"):
        load_volume("marschner-lobb:big")
    v = load_volume("marschner-lobb:16")
    assert v.array.shape == (16, 16, 16) and v.bbox_min == (-1, -1, -1)


def test_marschner_lobb_grid_and_gradient():
    g = marschner_lobb_grid(8)
    c = -1 + (np.arange(8) + 0.5) / 4
    assert g[3, 2, 1] == pytest.approx(marschner_lobb(c[1], c[2], c[3]), rel=1e-6)
    assert 0 <= g.min() and g.max() <= 1
    p = np.array([0.3, -0.2, 0.1])
    h = 1e-6
    fd = [(marschner_lobb(*(p + h * e)) - marschner_lobb(*(p - h * e))) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(marschner_lobb_gradient(*p), fd, rtol=1e-6)
