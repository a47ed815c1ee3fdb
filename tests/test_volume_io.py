"""Volume files: each format loads with its physical extent; bad files get clear errors."""
import io
import os
import plistlib
import tarfile

import numpy as np
import pytest
import mitsuba as mi

from conftest import CT_HEAD, MRI_HEAD
from dvr_mi.volumes.marschner_lobb import marschner_lobb, marschner_lobb_gradient, marschner_lobb_grid
from dvr_mi.volumes.files import VolumeFileError, load_volume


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


# -- Zarr ---------------------------------------------------------------------------------------
def write_ome_zarr(path, data, spacing_zyx=(1.5, 0.5, 0.5), zarr_format=2):
    """An OME-Zarr 0.4 multiscale image of two levels (the second every other voxel), chunked and
    compressed, as OME-Zarr writers store one."""
    import zarr
    group = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    levels = [data, data[::2, ::2, ::2]]
    for i, level in enumerate(levels):
        a = group.create_array(str(i), shape=level.shape, chunks=(8, 8, 8), dtype=level.dtype)
        a[:] = level
    group.attrs["multiscales"] = [{
        "version": "0.4", "axes": [{"name": n, "type": "space", "unit": "millimeter"} for n in "zyx"],
        "datasets": [{"path": str(i), "coordinateTransformations": [
            {"type": "scale", "scale": [s * 2 ** i for s in spacing_zyx]}]} for i in range(2)]}]
    return levels


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_zarr_array_equals_the_npy_volume(tmp_path, zarr_format):
    import zarr
    from dvr_mi.volumes.files import load_region, volume_header
    data = marschner_lobb_grid(20)
    np.save(tmp_path / "v.npy", data)
    a = zarr.create_array(str(tmp_path / "v.zarr"), shape=data.shape, chunks=(7, 6, 5), dtype="float32",
                          zarr_format=zarr_format)
    a[:] = data
    ref, vol = load_volume(str(tmp_path / "v.npy")), load_volume(str(tmp_path / "v.zarr"))
    assert np.array_equal(vol.array, ref.array) and (vol.bbox_min, vol.bbox_max) == (ref.bbox_min, ref.bbox_max)
    h = volume_header(str(tmp_path / "v.zarr"))
    assert (h.resolution, h.bbox_min, h.bbox_max) == (ref.resolution, ref.bbox_min, ref.bbox_max)
    assert np.array_equal(load_region(str(tmp_path / "v.zarr"), (3, 1, 4), (11, 19, 9)), data[4:9, 1:19, 3:11])


def test_ome_zarr_levels_keep_the_physical_extent(tmp_path):
    from dvr_mi.volumes.files import volume_header
    data = marschner_lobb_grid(16)
    levels = write_ome_zarr(tmp_path / "img.zarr", data)
    full = load_volume(str(tmp_path / "img.zarr"))                      # the group: level 0
    half = load_volume(str(tmp_path / "img.zarr/1"))
    assert np.array_equal(full.array, levels[0]) and np.array_equal(half.array, levels[1])
    assert full.voxel_size == pytest.approx((0.5, 0.5, 1.5)) and half.voxel_size == pytest.approx((1.0, 1.0, 3.0))
    assert full.bbox_max == pytest.approx((4.0, 4.0, 12.0)) and half.bbox_max == pytest.approx(full.bbox_max)
    assert volume_header(str(tmp_path / "img.zarr/1")).resolution == (8, 8, 8)


def test_a_brick_reads_only_the_chunks_it_touches(tmp_path, monkeypatch):
    import zarr
    from zarr.storage import LocalStore
    from dvr_mi.volumes.files import load_region
    data = marschner_lobb_grid(32)
    a = zarr.create_array(str(tmp_path / "v.zarr"), shape=data.shape, chunks=(8, 8, 8), dtype="float32")
    a[:] = data
    read = []
    original = LocalStore.get

    async def logged(self, key, *args, **kw):
        read.append(key)
        return await original(self, key, *args, **kw)
    monkeypatch.setattr(LocalStore, "get", logged)
    region = load_region(str(tmp_path / "v.zarr"), (0, 0, 0), (10, 8, 8))      # x 0..10: 2 chunks
    assert np.array_equal(region, data[:8, :8, :10])
    chunks = [k for k in read if k.startswith("c/")]
    assert sorted(chunks) == ["c/0/0/0", "c/0/0/1"], read


def test_bad_zarr_stores_are_named(tmp_path):
    import zarr
    group = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    group.create_array("density", shape=(4, 4, 4), dtype="float32")
    with pytest.raises(VolumeFileError, match=r"g.zarr': a Zarr group without OME-Zarr 'multiscales' metadata; "
                                              r"name one of its arrays: density"):
        load_volume(str(tmp_path / "g.zarr"))
    zarr.create_array(str(tmp_path / "rgb.zarr"), shape=(3, 4, 4, 4), dtype="float32")
    with pytest.raises(VolumeFileError, match=r"expected a 3-D \(Z, Y, X\) array .* got shape \[3, 4, 4, 4\]"):
        load_volume(str(tmp_path / "rgb.zarr"))
    (tmp_path / "empty.zarr").mkdir()
    with pytest.raises(VolumeFileError, match="empty.zarr': not a Zarr array or group"):
        load_volume(str(tmp_path / "empty.zarr"))
    with pytest.raises(VolumeFileError, match="missing.zarr' not found"):
        load_volume(str(tmp_path / "missing.zarr"))


def test_tfmedium_renders_a_zarr_volume_as_the_npy_one(tmp_path):
    import zarr
    data = marschner_lobb_grid(16)
    np.save(tmp_path / "v.npy", data)
    a = zarr.create_array(str(tmp_path / "v.zarr"), shape=data.shape, chunks=(8, 8, 8), dtype="float32")
    a[:] = data

    def render(name):
        return np.array(mi.render(mi.load_dict({
            "type": "scene", "integrator": {"type": "dvr"},
            "sensor": {"type": "perspective", "to_world": mi.ScalarTransform4f().look_at([30, 20, 25], [0, 0, 0], [0, 0, 1]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16}},
            "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale(8),
                     "interior": {"type": "tfmedium", "filename": str(tmp_path / name),
                                  "transfer_function": "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0"}}})))
    # the same voxels: the same image, but for the order in which the film's threads add their
    # samples (a float32 rounding unit: 3e-7 measured at 0.83, in some runs)
    np.testing.assert_allclose(render("v.zarr"), render("v.npy"), rtol=0, atol=1e-6)


def test_a_volume_read_once_is_handed_to_the_tfmedium_of_its_scene(tmp_path):
    """``dvr-mi render VOLUME`` and the viewer load the scene written for a volume with the
    volume they read: the image is the one of the scene loaded from the file, bit for bit, and
    the medium holds the handed voxels (here changed after reading, so a second read would show)."""
    import dataclasses
    from dvr_mi.media.handoff import load_scene
    from dvr_mi.volumes.scene import write_scene
    p = str(tmp_path / "v.npy")
    np.save(p, np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6))
    vol = load_volume(p)
    xml = write_scene(p, vol, "auto", str(tmp_path / "v.xml"), res=16, spp=1)

    def data(scene):
        return np.array(scene.shapes()[0].interior_medium().data_tensor().array)
    read, handed = mi.load_file(xml), load_scene(xml, vol, p)
    assert np.array_equal(np.array(mi.render(read, seed=2)), np.array(mi.render(handed, seed=2)))
    changed = dataclasses.replace(vol, array=vol.array * 0.5)
    assert np.array_equal(data(load_scene(xml, changed, p)), 0.5 * data(read))
    assert np.array_equal(data(load_scene(xml, changed, str(tmp_path / "other.npy"))), data(read))   # not its file


# -- a frame or a component of a 4-D or multi-component file ------------------------------------
def frames_nifti(path, frames=3):
    """A 4-D NIfTI (X, Y, Z, T) of 1 mm voxels whose frame t holds the 3-D ramp plus 100 t."""
    import nibabel
    data = np.stack([np.transpose(ramp((4, 5, 6)), (2, 1, 0)) + 100.0 * t for t in range(frames)], axis=-1)
    nibabel.save(nibabel.Nifti1Image(data.astype(np.float32), np.eye(4)), path)
    return data


def test_a_frame_of_a_4d_nifti(tmp_path):
    from dvr_mi.volumes.files import Pick
    p = str(tmp_path / "t.nii.gz")
    data = frames_nifti(p)
    with pytest.raises(VolumeFileError, match=r"3 frames \(a 4-D image\); choose one with frame 0\.\.2 "
                                              r"\(dvr-mi --frame, tfmedium 'frame'\)"):
        load_volume(p)
    v = load_volume(p, pick=Pick(frame=2))
    np.testing.assert_array_equal(v.array, np.transpose(data[..., 2], (2, 1, 0)))
    assert v.resolution == (6, 5, 4)
    with pytest.raises(VolumeFileError, match=r"frame 3 is out of range: it holds 3 frames \(a 4-D image\), frame 0\.\.2"):
        load_volume(p, pick=Pick(frame=3))
    with pytest.raises(VolumeFileError, match="component 0: the file holds one value per voxel"):
        load_volume(p, pick=Pick(frame=0, component=0))
    np.save(str(tmp_path / "v.npy"), ramp())
    with pytest.raises(VolumeFileError, match=r"frame 1: the file holds one frame \(a 3-D image\)"):
        load_volume(str(tmp_path / "v.npy"), pick=Pick(frame=1))
    with pytest.raises(VolumeFileError, match="component must be an index"):
        Pick.of(component="x")


def test_a_component_of_a_vector_metaimage_and_vti(tmp_path):
    """ITK's vector image (3 components per voxel) and a VTK array of 3 components: one of them,
    or their magnitude."""
    import SimpleITK as sitk
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
    from dvr_mi.volumes.files import Pick
    vec = np.stack([ramp(), 2 * ramp(), np.full((3, 4, 5), 7.0, np.float32)], axis=-1)    # (Z, Y, X, 3)
    sitk.WriteImage(sitk.GetImageFromArray(vec, isVector=True), str(tmp_path / "v.mha"))
    image = vtkImageData()
    image.SetDimensions(5, 4, 3)
    image.GetPointData().SetScalars(numpy_to_vtk(vec.reshape(-1, 3), deep=True))
    writer = vtkXMLImageDataWriter()
    writer.SetFileName(str(tmp_path / "v.vti"))
    writer.SetInputData(image)
    assert writer.Write() == 1
    for name in ("v.mha", "v.vti"):
        p = str(tmp_path / name)
        with pytest.raises(VolumeFileError, match=r"3 components per voxel; choose one with component 0\.\.2 "
                                                  r"or 'magnitude'"):
            load_volume(p)
        np.testing.assert_array_equal(load_volume(p, pick=Pick(component=1)).array, 2 * ramp())
        np.testing.assert_allclose(load_volume(p, pick=Pick.of(component="magnitude")).array,
                                   np.sqrt(5 * ramp() ** 2 + 49), rtol=1e-6)
        with pytest.raises(VolumeFileError, match="component 3 is out of range"):
            load_volume(p, pick=Pick(component=3))


def test_tfmedium_reads_the_frame_it_is_given(tmp_path):
    """``frame`` in a scene: the same image as the 3-D file of that frame; a bad one is named.
    Box-filtered: each sample lands in its own pixel (a wider filter's splats from neighbouring
    pixels' lanes add up in the order the threads run them, which can differ in the last bit
    from one render of the same scene to the next: docs/accuracy.md, repeated renders)."""
    import nibabel
    p = str(tmp_path / "t.nii.gz")
    data = frames_nifti(p)
    nibabel.save(nibabel.Nifti1Image(data[..., 1].astype(np.float32), np.eye(4)), str(tmp_path / "one.nii.gz"))

    def render(filename, extra=""):
        scene = mi.load_string(f'''<scene version="3.0.0"><integrator type="dvr"/>
            <sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 20" target="0, 0, 0" up="0, 1, 0"/>
            </transform><film type="hdrfilm"><integer name="width" value="12"/><integer name="height" value="12"/>
            <rfilter type="box"/></film></sensor><shape type="cube"><transform name="to_world"><scale value="3"/></transform>
            <bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename" value="{filename}"/>
            {extra}<string name="placement" value="centred"/>
            <string name="transfer_function" value="0 1 1 1 0; 300 1 0.5 0.2 0.5"/></medium></shape></scene>''')
        return np.array(mi.render(scene, seed=1))
    a, b = render(p, '<integer name="frame" value="1"/>'), render(str(tmp_path / "one.nii.gz"))
    differ = np.argwhere(a != b)
    assert len(differ) == 0, (f"{len(differ)} values differ, the first at {differ[:4].tolist()}: "
                              f"{a[tuple(differ[0])]!r} against {b[tuple(differ[0])]!r}; largest |difference| "
                              f"{np.abs(a - b).max():.3g} of {np.abs(b).max():.3g}")
    with pytest.raises(Exception, match="parameter 'filename'.*3 frames"):
        render(p)
    with pytest.raises(Exception, match="tfmedium: parameter 'frame' must be an integer >= 0, got -1"):
        render(p, '<integer name="frame" value="-1"/>')


def test_a_frame_and_a_component_of_a_nrrd(tmp_path):
    """NRRD's axis kinds say which axes are space: a ``vector`` axis gives components, a ``time``
    axis frames, both in one file; the space directions of the other axes place the volume."""
    import nrrd
    from dvr_mi.volumes.files import Pick
    a = ramp()                                                    # (Z, Y, X) = (3, 4, 5)
    data = np.stack([np.stack([a + 100 * t, 2 * a + 100 * t]) for t in range(3)])    # (T, C, Z, Y, X)
    header = {"kinds": ["domain", "domain", "domain", "vector", "time"], "space": "right-anterior-superior",
              "space directions": [[2.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [np.nan] * 3, [np.nan] * 3], "space origin": [1.0, 2.0, 3.0]}
    nrrd.write(str(tmp_path / "tv.nrrd"), data, header, index_order="C")
    p = str(tmp_path / "tv.nrrd")
    with pytest.raises(VolumeFileError, match="2 components per voxel; choose one with component 0..1"):
        load_volume(p, pick=Pick(frame=1))
    with pytest.raises(VolumeFileError, match="3 frames"):
        load_volume(p, pick=Pick(component=0))
    v = load_volume(p, pick=Pick(frame=2, component=1))
    np.testing.assert_array_equal(v.array, 2 * a + 200)
    assert v.voxel_size == pytest.approx((2.0, 2.0, 3.0)) and v.origin == pytest.approx((1.0, 2.0, 3.0))
