"""dvr_mi.rules.preintegrated.tables: the exact segment integral, the 2-D table, the exact optical depth."""
import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

from dvr_mi.rules.preintegrated import tables as P
from dvr_mi.classification.transfer_function import control_points, parse_inline

SHARP = "0 0 0 0 0; 100 0.2 0.5 1 0; 101.5 1 0.5 0.2 8; 103 0.3 1 0.1 0; 200 1 1 1 0.5; 255 0.5 0.2 0.1 3"


def _profile(text, Float):
    x, v = control_points(parse_inline(text))
    return P.KnotProfile(x, v, 3, 1.0, Float)


def direct(tf, xf, xb, h, n=400_000):
    """Float64 reference: the segment cut at the transfer function's knots (so every piece is
    smooth), each piece by composite Simpson sums of the emission with the exact optical depth
    in front of each node (cumulative trapezoid on a 2n-point grid: sigma is linear there)."""
    knots = np.unique(np.concatenate([tf.color_x, tf.sigma_x]))
    cuts = [0.0, h]
    if xb != xf:
        cuts += [h * (k - xf) / (xb - xf) for k in knots if 0.0 < h * (k - xf) / (xb - xf) < h]
    cuts = np.unique(cuts)
    tau, C = 0.0, np.zeros(3)
    for a, b in zip(cuts[:-1], cuts[1:]):
        t = np.linspace(a, b, 2 * (n // len(cuts)) + 1)
        s = xf + (xb - xf) * t / h if h > 0 else np.full_like(t, xf)
        rgb, sig = tf.evaluate(s)
        local = np.concatenate([[0.0], np.cumsum(0.5 * (sig[1:] + sig[:-1]) * np.diff(t))])
        w = np.ones_like(t)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0
        w *= (t[1] - t[0]) / 3.0
        C += np.exp(-tau) * (w[:, None] * rgb * (sig * np.exp(-local))[:, None]).sum(0)
        tau += local[-1]
    return tau, C


CASES = [(0, 255, 1.0), (255, 0, 1.0), (50, 150, 0.7), (150, 50, 0.7), (101, 101, 2.0), (90, 110, 3.0),
         (110, 90, 3.0), (101.5, 101.5, 0.3), (300, -20, 5.0), (120, 130, 40.0), (101, 102, 0.05)]


def test_segment_integral_matches_direct_float64_integration():
    tf = parse_inline(SHARP)
    xf, xb, h = (mi.Float64([c[i] for c in CASES]) for i in range(3))
    tau, C, alpha = P.segment_integral(_profile(SHARP, mi.Float64), xf, xb, h)
    for i, (f, b, hh) in enumerate(CASES):
        ref_tau, ref_C = direct(tf, f, b, hh)
        assert tau[0][i] == pytest.approx(ref_tau, rel=1e-9, abs=1e-12)
        got = np.array([C[c][i] for c in range(3)])
        assert np.max(np.abs(got - ref_C)) <= 3e-7 * max(np.max(ref_C), 1e-3), (f, b, hh, got, ref_C)
        assert alpha[i] == pytest.approx(1.0 - np.exp(-ref_tau), rel=1e-9)


def test_segment_integral_worked_example_and_float32():
    # step: sigma 0 below x = 1, 2 above, colour 1; s from 0 to 2 over h = 1
    text = "0 1 1 1 0; 1 1 1 1 0; 1 1 1 1 2; 2 1 1 1 2"
    tau, C, _ = P.segment_integral(_profile(text, mi.Float64), mi.Float64(0.0), mi.Float64(2.0), mi.Float64(1.0))
    assert tau[0][0] == pytest.approx(1.0, rel=1e-12)
    assert C[0][0] == pytest.approx(1.0 - np.exp(-1.0), rel=1e-9)
    # the render-time float32 version agrees with float64 to float32 precision
    xf, xb, h = ([c[i] for c in CASES] for i in range(3))
    t64, C64, _ = P.segment_integral(_profile(SHARP, mi.Float64), mi.Float64(xf), mi.Float64(xb), mi.Float64(h))
    t32, C32, _ = P.segment_integral(_profile(SHARP, mi.Float), mi.Float(xf), mi.Float(xb), mi.Float(h))
    assert np.allclose(np.array(t32[0]), np.array(t64[0]), rtol=2e-5)
    assert np.allclose(np.array(C32[1]), np.array(C64[1]), rtol=2e-5, atol=1e-6)


def test_opaque_segments_stop_and_panels_stay_accurate():
    # sigma 1e4 over 1 world unit: tau capped at the cutoff, C = c (1 - T) with T ~ 0
    text = "0 0.5 0.5 0.5 10000; 1 0.5 0.5 0.5 10000"
    tau, C, alpha = P.segment_integral(_profile(text, mi.Float64), mi.Float64(0.3), mi.Float64(0.7), mi.Float64(1.0))
    assert P.DEPTH_CUTOFF <= tau[0][0] < P.DEPTH_CUTOFF + 2 * P.PANEL_DEPTH
    assert C[0][0] == pytest.approx(0.5, rel=1e-8) and alpha[0] == pytest.approx(1.0, abs=1e-8)


def test_panel_fraction_and_panel_worked_numbers():
    for l, s0, s1 in [(1.0, 4.0, 4.0), (1.0, 0.0, 8.0), (0.3, 9.0, 1.0)]:
        f = P.panel_fraction(l, s0, s1)
        assert l * (s0 * f + 0.5 * (s1 - s0) * f * f) == pytest.approx(P.PANEL_DEPTH, rel=1e-12)
    tau, C = P.panel(1.0, [1.0], [1.0], [1.0], [1.0])
    assert tau[0] == 1.0 and C[0] == pytest.approx(1.0 - np.exp(-1.0), rel=1e-9)


def test_table_resolution_resolves_the_narrowest_feature():
    # at least TABLE_MIN entries, as a multiple of the knots' grid (integers of 0..255) plus one
    assert P.table_resolution(np.array([0.0, 100.0, 103.0, 255.0]), 0.0, 255.0) == 766
    # a 0.5-unit gap of 0..255 needs 1020 cells (two per gap)
    assert P.table_resolution(np.array([0.0, 100.0, 101.0, 255.0]), 0.0, 255.0) == 766
    assert P.table_resolution(np.array([0.0, 100.0, 100.5, 255.0]), 0.0, 255.0) == 1021
    # never more than the cap
    assert P.table_resolution(np.array([0.0, 0.001, 1.0]), 0.0, 1.0) == P.TABLE_MAX


def test_table_entries_are_the_direct_integral():
    tf = parse_inline(SHARP)
    R = 256 * 2 + 1
    table = P.PreintegrationTable(_profile(SHARP, mi.Float64), 0.0, 255.0, 0.8, R)
    assert table.size == R and table.nbytes == 16 * R * R and table.build_seconds < 5.0
    rng = np.random.default_rng(3)
    i, j = rng.integers(0, R, 40), rng.integers(0, R, 40)
    i[:4], j[:4] = [200, 201, 202, 204], [204, 200, 203, 199]      # around the sharp band
    sf, sb = i * 255.0 / (R - 1), j * 255.0 / (R - 1)
    C, alpha = table.lookup(mi.Float(sf), mi.Float(sb))
    for k in range(len(i)):
        ref_tau, ref_C = direct(tf, sf[k], sb[k], 0.8)
        # float32 entries read at float32 texture coordinates (a node is met to ~1e-5 of a cell)
        assert alpha[k] == pytest.approx(1.0 - np.exp(-ref_tau), abs=1e-5)
        assert np.max(np.abs(np.array([C[c][k] for c in range(3)]) - ref_C)) <= 1e-5


def test_depth_table_mean_for_ends_a_few_float32_units_apart():
    """A ray through nearly constant data: ends 1 to 3 float32 units apart in a fine table
    (4101 entries over [0, 1], as a tfmedium's), where a cell offset's rounding is as large as
    the ends' difference. The mean is sigma there (it was up to 1e-3 off: a quotient of two tiny
    differences that round apart)."""
    x = np.linspace(0.0, 1.0, 4101)
    sigma = np.interp(x, [0.0, 0.3, 0.7, 1.0], [0.0, 0.3, 0.1, 0.0])
    depth = P.DepthTable(sigma, 0.0, 1.0, mi.Float(1.0))
    rng = np.random.default_rng(2)
    sf = rng.uniform(0.01, 0.99, 400).astype(np.float32)
    sb = sf + (np.arange(400) % 3 + 1).astype(np.float32) * np.spacing(sf)
    got = np.array(depth.mean_sigma(mi.Float(sf), mi.Float(sb)))
    ref = np.interp(0.5 * (sf.astype(np.float64) + sb), x, sigma)
    assert np.max(np.abs(got - ref) / ref) <= 1e-5, np.max(np.abs(got - ref) / ref)


def test_depth_table_is_exact_for_any_pair():
    tf = parse_inline(SHARP)
    n = 256
    x = np.linspace(0.0, 255.0, n)
    sigma = tf.evaluate(x)[1]
    depth = P.DepthTable(sigma, 0.0, 255.0, mi.Float(1.0))
    rng = np.random.default_rng(0)
    sf, sb = rng.uniform(-20, 280, 300), rng.uniform(-20, 280, 300)
    sb[:50] = sf[:50] + rng.normal(0, 1e-3, 50)                    # nearly equal ends: no cancellation
    sf[50:60] = np.floor(sf[50:60]) + 0.9999                         # across a cell boundary
    sb[50:60] = np.floor(sf[50:60]) + 1.0002
    sb[60] = sf[60]
    got = np.array(depth.mean_sigma(mi.Float(sf), mi.Float(sb)))
    fine = np.linspace(0, 1, 200001)
    for k in range(len(sf)):
        s = sf[k] + (sb[k] - sf[k]) * fine
        ref = np.trapezoid(np.interp(s, x, sigma), fine)
        assert got[k] == pytest.approx(ref, rel=2e-5, abs=2e-6 * sigma.max())
