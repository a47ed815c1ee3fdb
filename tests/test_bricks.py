"""dvr_mi.media.bricks and the brick reads of dvr_mi.volumes.files: layouts that partition the grid,
ghost regions, and region reads equal to slices of the whole volume."""
import struct

import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.media.bricks import GHOST, layout, parse_spec, read_region, split_counts, world_box
from dvr_mi.volumes.files import load_region, load_volume, volume_header


@pytest.mark.parametrize("n, res", [(1, (5, 6, 7)), (3, (21, 21, 21)), (5, (10, 4, 4)), (7, (21, 9, 5)),
                                    (8, (16, 16, 16)), (12, (30, 20, 10))])
def test_layout_partitions_the_grid(n, res):
    bricks = layout(n, res)
    assert len(bricks) == n
    owner = np.zeros(res[::-1], int)
    for b in bricks:
        owner[b.lo[2]:b.hi[2], b.lo[1]:b.hi[1], b.lo[0]:b.hi[0]] += 1
        assert all(h > l for l, h in zip(b.lo, b.hi))
    assert np.all(owner == 1)                       # every voxel in exactly one brick
    counts = split_counts(n, res)
    assert np.prod(counts) == n and all(c <= r for c, r in zip(counts, res))


def test_split_counts_prefers_cubes_and_refuses_what_does_not_fit():
    assert split_counts(4, (64, 64, 64)) == (2, 2, 1)
    assert split_counts(8, (64, 64, 64)) == (2, 2, 2)
    assert split_counts(5, (10, 4, 4)) == (5, 1, 1)
    with pytest.raises(ValueError, match="7 bricks do not fit a grid of \\[2, 2, 2\\]"):
        split_counts(7, (2, 2, 2))
    with pytest.raises(ValueError, match=">= 1"):
        split_counts(0, (2, 2, 2))


def test_ghost_region_and_world_box():
    assert read_region((2, 0, 0), (4, 4, 4), (10, 4, 4)) == ((0, 0, 0), (7, 4, 4))
    assert GHOST == 3
    lo, hi = world_box((2, 0, 0), (4, 4, 4), (10, 4, 4), (-5, -2, -2), (5, 2, 2))
    assert lo == [-3.0, -2.0, -2.0] and hi == [-1.0, 2.0, 2.0]


def test_parse_spec_checks_ranges():
    assert parse_spec("1 2 3 4 5 6", (10, 10, 10)) == ((1, 2, 3), (4, 5, 6))
    with pytest.raises(ValueError, match="six integers"):
        parse_spec("1 2 3", (10, 10, 10))
    with pytest.raises(ValueError, match="the y range \\[5, 3\\) must lie in \\[0, 10\\]"):
        parse_spec("0 5 0 1 3 1", (10, 10, 10))


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(1)
    a = rng.random((7, 6, 5)).astype(np.float32)           # (Z, Y, X)
    np.save(tmp_path / "v.npy", a)
    import nibabel
    nibabel.save(nibabel.Nifti1Image(np.transpose(a, (2, 1, 0)), np.diag([0.5, 2.0, 1.0, 1.0])), tmp_path / "v.nii.gz")
    with open(tmp_path / "v.vol", "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<5i", 1, 5, 6, 7, 1) + struct.pack("<6f", 0, 0, 0, 1, 2, 3))
        f.write(a.astype("<f4").tobytes())
    return tmp_path, a


@pytest.mark.parametrize("name", ["v.npy", "v.nii.gz", "v.vol"])
def test_region_reads_equal_slices_of_the_whole_volume(files, name):
    folder, a = files
    path = str(folder / name)
    whole = load_volume(path)
    h = volume_header(path)
    res, lo, hi = h.resolution, h.bbox_min, h.bbox_max
    assert res == whole.resolution
    np.testing.assert_allclose(lo, whole.bbox_min, rtol=1e-12)
    np.testing.assert_allclose(hi, whole.bbox_max, rtol=1e-12)
    got = load_region(path, (1, 2, 3), (4, 6, 5))
    np.testing.assert_array_equal(got, whole.array[3:5, 2:6, 1:4])


def test_tfmedium_brick_parameter_errors(files):
    folder, _ = files
    tf = "0 0 0 0 0; 1 1 1 1 1"
    with pytest.raises(Exception, match="'brick'.*applies to 'filename' volumes only"):
        mi.load_dict({"type": "tfmedium", "transfer_function": tf, "brick": "0 0 0 1 1 1",
                      "data": {"type": "gridvolume", "data": mi.TensorXf(np.zeros((2, 2, 2, 1), np.float32))}})
    with pytest.raises(Exception, match="six integers"):
        mi.load_dict({"type": "tfmedium", "transfer_function": tf, "brick": "0 0", "filename": str(folder / "v.npy")})
    with pytest.raises(Exception, match="axis-aligned placement"):
        mi.load_dict({"type": "tfmedium", "transfer_function": tf, "brick": "0 0 0 1 1 1",
                      "filename": str(folder / "v.npy"), "to_world": mi.ScalarTransform4f().rotate([0, 0, 1], 30)})
    m = mi.load_dict({"type": "tfmedium", "transfer_function": tf, "brick": "1 1 1 3 3 3",
                      "filename": str(folder / "v.npy")})
    assert list(m.volume.resolution()) == [5, 6, 6]        # owned 2^3 and 3 ghost voxels, clipped to the grid
    assert np.allclose(list(m.owned_box().min), [-1.5, -2.0, -2.5]) and np.allclose(list(m.owned_box().max), [0.5, 0, -0.5])
