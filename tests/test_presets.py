"""Transfer-function presets (dvr_mi.classification.presets): the ParaView files, the histogram statistics and ``auto``."""
import json

import numpy as np
import pytest

from conftest import CT_HEAD, MRI_HEAD
from dvr_mi.classification import presets
from dvr_mi.classification.transfer_function import TransferFunctionError
from dvr_mi.volumes.files import centred, load_volume


def test_names_and_files_are_paraview_presets():
    assert presets.names() == ["ct-bone", "ct-lung", "ct-skin", "ct-soft-tissue", "mr-default", "auto"]
    for name in presets.names()[:-1]:
        with open(presets.path_of(name)) as f:
            doc = json.load(f)
        assert isinstance(doc, list) and {"Name", "RGBPoints", "Points", "ColorSpace"} <= set(doc[0])
    assert presets.path_of("CT-Bone") == presets.path_of("ct-bone")
    with pytest.raises(TransferFunctionError, match="unknown preset 'ct-liver'; presets: ct-bone, "):
        presets.path_of("ct-liver")


def test_ct_presets_classify_in_hounsfield_units():
    """Each CT preset shows its tissue and hides air (-1000 HU): ParaView opacity per mm -> extinction."""
    air = centred(np.full((2, 2, 2), -1000.0))
    shows = {"ct-bone": 1000.0, "ct-soft-tissue": 40.0, "ct-lung": -700.0, "ct-skin": 0.0}
    hides = {"ct-bone": 40.0, "ct-soft-tissue": -1000.0, "ct-lung": -1000.0, "ct-skin": -1000.0}
    for name, hu in shows.items():
        tf = presets.transfer_function_for(name, air)
        (sigma_on,), (sigma_off,) = tf.evaluate(np.array([hu]))[1], tf.evaluate(np.array([hides[name]]))[1]
        assert sigma_on > 0.001 and sigma_off == 0, name


def test_otsu_and_foreground_of_a_scan_in_air():
    rng = np.random.default_rng(1)
    air, body = rng.normal(0, 5, 80_000), rng.normal(100, 10, 20_000)
    scan = np.r_[air, body]
    t, h = presets.foreground(scan)
    assert np.mean(air > t) < 1e-3 and np.mean(body < t) < 1e-3     # the cut lies in the gap
    assert abs(h - np.percentile(scan, 99.5)) < 1e-9
    with pytest.raises(TransferFunctionError, match=r"holds one value \(7\) in every voxel"):
        presets.foreground(np.full(1000, 7.0))


@pytest.mark.needs_data(CT_HEAD)
@pytest.mark.needs_data(MRI_HEAD)
def test_auto_and_mr_default_on_real_heads():
    ct, mri = load_volume(CT_HEAD), load_volume(MRI_HEAD)
    t, h = presets.foreground(ct.array)
    assert -900 < t < -150 and 1000 < h < 2000           # between air and soft tissue; bone at the top
    tf = presets.transfer_function_for("auto", ct)
    sigma = tf.evaluate(np.array([-1000.0, t, 40.0, h, 3000.0]))[1]
    assert sigma[0] == sigma[1] == 0 and 0 < sigma[2] < sigma[3] == sigma[4]
    np.testing.assert_allclose(sigma[3] * 108 * 1.5, presets.AUTO_DEPTH)   # top x the shortest extent (z)
    assert tf.color_rgb.max() <= 0.8
    mt, mh = presets.foreground(mri.array)
    tf = presets.transfer_function_for("mr-default", mri)
    assert tf.sigma_x[0] == pytest.approx(mt) and tf.sigma_x[-1] == pytest.approx(mh)
    assert tf.evaluate(np.array([mt - 1]))[1][0] == 0 and tf.evaluate(np.array([mh]))[1][0] > 0
