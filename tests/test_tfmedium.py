"""tfmedium (dvr_mi/media/tfmedium.py): classification is the transfer function, the lookup table is
exact where it can be, a new transfer function changes the medium in place, bad voxels are
sanitised, and any volume loads as given (its parameter errors: test_params.py)."""
import numpy as np
import pytest
import mitsuba as mi

from conftest import error_text, perspective
from dvr_mi.classification.transfer_function import parse_inline

TF = "0 0.1 0.2 0.9 0; 0.3 0.8 0.4 0.1 2.5; 0.55 1 1 0.5 9; 1 0 0.3 0.3 1"


def medium(tf=TF, data=None, **kw):
    data = np.linspace(0, 1, 30, dtype=np.float32).reshape(2, 3, 5) if data is None else data
    return mi.load_dict({"type": "tfmedium", "transfer_function": tf, **kw,
                         "data": {"type": "gridvolume", "data": mi.TensorXf(data[..., None])}})


def rows(x):
    """A Dr.Jit colour or spectrum as (N, 3) float64."""
    a = np.array(x, np.float64)
    return a.T if a.ndim == 2 and a.shape[0] == 3 else a.reshape(-1, 3)


def classified(m, s, expand):
    """(sigma (N,), colour (N, 3)) of data values s."""
    sigma, colour = m.classify(mi.Float(np.asarray(s, np.float32)), mi.Spectrum(0.0), True, expand)
    return rows(sigma)[:, 0], rows(colour)


@pytest.mark.parametrize("expand", [False, True], ids=["arithmetic", "table"])
def test_classification_is_the_transfer_function(expand):
    """Both paths (knots in arithmetic, the lookup table of adjoint passes) against the float64
    transfer function, at data values on, between and outside its control points; the table's
    entries fall on the control points here, so both are exact to float32."""
    m = medium()
    s = np.array([-0.5, 0.0, 0.1, 0.3, 0.31, 0.42, 0.55, 0.77, 1.0, 1.5])
    sigma, colour = classified(m, s, expand)
    rgb, ref_sigma = parse_inline(TF).evaluate(s)
    assert np.allclose(sigma, ref_sigma, rtol=1e-5, atol=1e-6)
    assert np.allclose(colour, rgb, rtol=1e-5, atol=1e-6)


def test_set_transfer_function_changes_the_medium_in_place():
    m = medium()
    before = classified(m, [0.55], False)[0]
    m.set_transfer_function("0 1 1 1 0; 1 1 1 1 2")
    after = classified(m, [0.55], False)[0]
    assert np.allclose(before, 9.0, rtol=1e-5) and np.allclose(after, 1.1, rtol=1e-5)


def test_a_volume_three_voxels_deep_loads_quietly(tmp_path, capfd):
    """A (3, Y, X) array is a tensor whose first axis Mitsuba's dict reader also tries as a
    3-vector (nanobind printed a failed conversion per load): it loads whole and silently."""
    a = np.random.default_rng(1).uniform(0, 1, (3, 4, 5)).astype(np.float32)
    np.save(tmp_path / "thin.npy", a)
    m = mi.load_dict({"type": "tfmedium", "filename": str(tmp_path / "thin.npy"), "transfer_function": TF})
    assert "nanobind" not in capfd.readouterr().err
    assert np.array_equal(np.array(m.data_tensor())[..., 0], a)
    brick = mi.load_dict({"type": "tfmedium", "filename": str(tmp_path / "thin.npy"), "transfer_function": TF,
                          "brick": "0 0 0 0 0 0"})              # a brick that owns nothing: 3^3 voxels read
    assert "nanobind" not in capfd.readouterr().err and brick.owned_box() is not None


def test_a_one_point_transfer_function_is_constant_everywhere():
    """One control point: every table entry is that point (the table was built by reading one
    entry past the values, stray memory that made an image NaN now and then)."""
    m = mi.load_dict({"type": "tfmedium", "transfer_function": "0.27 0.04 0.02 0.81 7.3",
                      "data": {"type": "gridvolume", "data": mi.TensorXf(np.full((1, 1, 1, 1), 0.6, np.float32))}})
    table = np.array(m.lut_table).reshape(-1, 4)
    assert np.allclose(table, [0.04, 0.02, 0.81, 7.3], rtol=1e-6)


def test_nan_and_inf_voxels_are_sanitised_with_a_warning(tmp_path):
    a = np.full((4, 4, 4), 0.5, np.float32)
    a[0, 0, 0], a[1, 2, 3], a[3, 3, 3] = np.nan, np.inf, -np.inf
    path = str(tmp_path / "bad.npy")
    np.save(path, a)
    with pytest.warns(RuntimeWarning, match=r"tfmedium: 3 of 64 voxels are NaN or infinite; replaced NaN and -inf by the smallest finite value \(0.5\)"):
        med = mi.load_dict({"type": "tfmedium", "filename": path, "transfer_function": "0 1 1 1 1; 1 1 1 1 1"})
    assert med.sanitized_voxels == 3
    with pytest.warns(RuntimeWarning):
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "dvr"},
                              "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                                         "to_world": mi.ScalarTransform4f().look_at([0, 0, 8], [0, 0, 0], [0, 1, 0])},
                              "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f().scale(2),
                                       "interior": {"type": "tfmedium", "filename": path,
                                                    "transfer_function": "0 1 1 1 1; 1 1 1 1 1"}}})
    assert np.all(np.isfinite(np.array(mi.render(scene))))
    np.save(path, np.full((2, 2, 2), np.nan, np.float32))
    with pytest.raises(Exception) as e:
        mi.load_dict({"type": "tfmedium", "filename": path, "transfer_function": "0 1 1 1 1"})
    assert "all 8 voxels are NaN or infinite" in error_text(e.value)


def _nifti_scene(path, affine, eye, target, up, quadrature, tmp_name):
    """A scene of a NIfTI file written with ``affine`` (the Marschner-Lobb signal, 20^3), its cube
    fitted to the placed box, seen from ``eye``."""
    import nibabel
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    from dvr_mi.volumes.files import load_volume
    from dvr_mi.volumes.scene import cube_matrix
    file = str(path / tmp_name)
    nibabel.save(nibabel.Nifti1Image(np.transpose(marschner_lobb_grid(20), (2, 1, 0)), affine), file)
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "dvr", "jitter": False, "quadrature": quadrature, "step_size": 0.5},
        "sensor": perspective(eye, 40, target=target, up=up, fov=35),
        "light": {"type": "constant", "radiance": 0.1},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": mi.ScalarTransform4f(cube_matrix(load_volume(file)).tolist()),
                 "interior": {"type": "tfmedium", "filename": file,
                              "transfer_function": "0 0.2 0.3 0.9 0; 0.5 0.9 0.6 0.2 0.4; 1 1 1 1 0.8"}},
    })


@pytest.mark.parametrize("quadrature", ["riemann", "split"])
def test_a_file_direction_places_the_grid_as_a_rigid_motion_of_the_scene(tmp_path, quadrature):
    """A grid placed by a rotated, translated NIfTI affine, seen by the camera moved with it,
    renders the same image as the unrotated grid: placement by the file's direction is a rigid
    motion of the whole scene, under the Riemann sum and the exact ray splitting alike."""
    s = np.diag([1.5, 1.0, 2.0])
    c, n = np.cos(0.7), np.sin(0.7)
    rotation = np.array([[c, -n, 0], [n * 0.6, c * 0.6, -0.8], [n * 0.8, c * 0.8, 0.6]])
    o_ref, t = np.array([-14.0, -9.5, -19.0]), np.array([40.0, -25.0, 7.0])

    def affine(lin, origin):
        a = np.eye(4)
        a[:3, :3], a[:3, 3] = lin, origin
        return a

    def move(p):
        return rotation @ (np.asarray(p) - o_ref) + t
    eye, target, up = np.array([50.0, 70.0, 40.0]), np.zeros(3), np.array([0.0, 0.0, 1.0])
    ref = mi.render(_nifti_scene(tmp_path, affine(s, o_ref), eye, target, up, quadrature, "ref.nii"), seed=3)
    rot = mi.render(_nifti_scene(tmp_path, affine(rotation @ s, t), move(eye), move(target), rotation @ up,
                                 quadrature, "rot.nii"), seed=3)
    ref, rot = np.array(ref), np.array(rot)
    assert ref.std() > 0.05                                   # the volume fills much of the view
    assert np.abs(ref - rot).mean() < 1e-4 and np.abs(ref - rot).max() < 5e-3


def test_placement_file_and_centred(tmp_path):
    import nibabel
    a = np.diag([2.0, 1.0, 1.0, 1.0])
    a[:3, 3] = [100.0, -50.0, 20.0]
    nibabel.save(nibabel.Nifti1Image(np.zeros((4, 6, 8), np.float32), a), str(tmp_path / "v.nii"))
    boxes = {}
    for mode in ("file", "centred"):
        m = mi.load_dict({"type": "tfmedium", "filename": str(tmp_path / "v.nii"), "placement": mode,
                          "transfer_function": "0 1 1 1 1"})
        boxes[mode] = (np.array(m.bbox().min), np.array(m.bbox().max))
    np.testing.assert_allclose(boxes["file"], [[99, -50.5, 19.5], [107, -44.5, 27.5]])   # voxel 0's centre at a[:3, 3]
    np.testing.assert_allclose(boxes["centred"], [[-4, -3, -4], [4, 3, 4]])
    with pytest.raises(Exception, match="parameter 'placement'.*allowed values: 'file', 'centred'"):
        mi.load_dict({"type": "tfmedium", "filename": str(tmp_path / "v.nii"), "placement": "middle",
                      "transfer_function": "0 1 1 1 1"})
