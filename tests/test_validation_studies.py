"""Quick versions of the validator's studies pass, and they catch a broken integrator."""
import os

import numpy as np
import pytest
import drjit as dr
import mitsuba as mi

import dvr_mi.render.marches
import dvr_mi.render.walks
from conftest import CT_HEAD
from dvr_mi.validation.studies import analytic as study_analytic, convergence as study_convergence, \
    gradients as study_gradients, inverse as study_inverse, normals as study_normals, placement as study_placement, \
    quadrature as study_quadrature, single_scatter as study_single_scatter, stress as study_stress, \
    time_error as study_time_error, volpath as study_volpath
from dvr_mi.validation.metrics import fit_order, mean_ciede2000, relative_rmse
from dvr_mi.validation.runner import run
from dvr_mi.validation.studies.time_error import time_at


def failed(result):
    return [c.name for c in result.checks if not c.passed]


def test_analytic_study_passes():
    r = study_analytic.run("quick")
    assert r.passed, failed(r)
    assert r.data["max_rel_error_exact_pixels"] < 1e-5


def test_convergence_study_orders():
    r = study_convergence.run("quick")
    assert r.passed, failed(r)
    assert 0.8 <= r.data["order_jitter_off"] <= 1.3          # the classical Riemann sum: first order
    assert 1.7 <= r.data["order_jitter_on"] <= 2.5           # stratified jitter: second order


@pytest.mark.parametrize("study", [study_normals, study_stress, study_volpath, study_single_scatter, study_placement,
                                   study_gradients,
                                   pytest.param(study_inverse, marks=pytest.mark.needs_data(CT_HEAD))],
                         ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_study_verdicts_pass(study):
    """Normals (orders in range), stress sweep (errors in bound, no NaN), and the volpath
    t-tests (absorption, single scattering, every grid placement), gradients against prbvolpath,
    the inverse problems converging."""
    r = study.run("quick")
    assert r.passed, failed(r)
    assert r.checks
    if study is study_stress:
        assert r.data["cases"] == study_stress.count("quick")


def test_time_error_sweep_measures_errors_that_fall():
    """The run-time study's sweep on one absorption scene, without its timings (a speed claim is
    the validator's and the benchmarks', never a test's): dvr's error against the float64
    reference falls at first order as the step halves, volpath's as 1 / sqrt(spp), and each
    point carries a time to read the speed-up from."""
    from dvr_mi.validation.scenes import pixel_centre_rays
    sc = study_time_error._Absorption("tfmedium", 4.0, 32)
    scene = sc.scene(dict(sc.dvr), 12)
    o, d = pixel_centre_rays(scene.sensors()[0])
    configs = [c for c in study_time_error.configs(sc, "quick")
               if c[0] == "dvr, jitter off" and c[1] in ("2 voxel", "1 voxel", "0.5 voxel")
               or c[0] == "volpath" and c[1] in ("4 spp", "64 spp")]
    pts = {(label, param): (t, err) for label, param, t, err in
           study_time_error.sweep(sc, scene, o, d, configs, 1, None)}
    dvr = [pts[("dvr, jitter off", f"{f} voxel")][1] for f in ("2", "1", "0.5")]
    print("dvr errors", dvr, "volpath 4 / 64 spp", pts[("volpath", "4 spp")][1] / pts[("volpath", "64 spp")][1])
    assert 1.4 < dvr[0] / dvr[1] < 3.0 and 1.4 < dvr[1] / dvr[2] < 3.0, dvr      # first order
    vp = pts[("volpath", "4 spp")][1] / pts[("volpath", "64 spp")][1]
    assert 2.5 < vp < 6.5, vp                                                    # sqrt(16) = 4
    assert all(t > 0 for t, _ in pts.values())


def broken_over(C, C_comp, T, tau, comp, tau_k, c):
    """alpha = sigma dx, unclamped: the textbook first-order mistake."""
    tau_next = tau + tau_k
    return type(C)(dr.fma(T * tau_k, c, C)), C_comp, tau_next, comp, dr.exp(-tau_next)


def test_unclamped_alpha_is_caught(monkeypatch):
    monkeypatch.setattr(dvr_mi.render.marches, "over", broken_over)
    r = study_analytic.run("quick")
    assert not r.passed
    assert any("sigma 50" in name for name in failed(r))


def test_missing_background_is_caught(monkeypatch):
    monkeypatch.setattr(dvr_mi.render.walks, "emitted_background", lambda *args, **kwargs: mi.Spectrum(0.0))
    r = study_analytic.run("quick")
    assert not r.passed and len(failed(r)) >= 10


def test_marching_the_whole_shape_is_caught(monkeypatch):
    """The mistake the placement study exists for: a heterogeneous grid read (clamped) over its
    whole bounding shape instead of its own box."""
    from dvr_mi.media.adapters import MitsubaAdapter
    monkeypatch.setattr(MitsubaAdapter, "clip", lambda self, ray, a, b: (a, b))
    monkeypatch.setattr(study_placement, "PHYSICS", ("absorption",))     # where the mistake shows
    r = study_placement.run("quick", only=["grid partly outside the shape"])
    assert not r.passed
    assert all("heterogeneous" in name for name in failed(r))


def emission_only_adjoint(L, L_comp, T, tau, tau_comp, tau_k, c):
    """An adjoint that forgets the attenuation of what lies behind a step (dL/dtau_k = -L')."""
    from dvr_mi.rules.compositing import over_adjoint
    *state, Lo = over_adjoint(L, L_comp, T, tau, tau_comp, tau_k, c)
    return (*state, T * (1.0 - dr.exp(-tau_k)) * c)


def test_a_broken_adjoint_is_caught_by_prbvolpath(monkeypatch):
    monkeypatch.setattr(dvr_mi.render.marches, "over_adjoint", emission_only_adjoint)
    r = study_gradients.run("quick")
    assert not r.passed


def test_metrics():
    ref = np.full((4, 4, 3), 0.5)
    assert relative_rmse(ref * 1.01, ref) == pytest.approx(0.01)
    assert mean_ciede2000(ref, ref) == 0.0
    assert 0.1 < mean_ciede2000(ref * 1.05, ref) < 5.0
    assert fit_order([1, 0.5, 0.25], [4, 1, 0.25]) == pytest.approx(2.0)
    t, extrapolated = time_at([0.1, 0.01], [1.0, 10.0], 1e-3)
    assert t == pytest.approx(100.0) and extrapolated
    t, extrapolated = time_at([0.1, 0.01], [1.0, 100.0], 1e-3, monte_carlo=True)
    assert t == pytest.approx(10000.0) and extrapolated          # time ~ error^-2


def test_runner_writes_report(tmp_path):
    results, path, seconds = run("quick", str(tmp_path), studies=(study_analytic,), stream=open("/dev/null", "w"))
    text = open(path).read()
    assert "Verdict: **PASS**" in text and "Analytic suite" in text
    import json
    data = json.load(open(tmp_path / "results.json"))
    assert data["passed"] and data["studies"][0]["data"]["cases"] == study_analytic.count("quick")


def test_an_interrupted_run_reports_the_studies_that_finished(tmp_path):
    """Ctrl-C during the second study: the report holds the first, says it is incomplete, and
    ``dvr-mi validate`` exits 130."""
    from types import SimpleNamespace
    from dvr_mi.validation import runner

    def interrupt(mode, progress=None, out_dir=None):
        raise KeyboardInterrupt
    stopped = SimpleNamespace(run=interrupt, count=lambda mode: 1)
    with pytest.raises(runner.Interrupted) as info:
        run("quick", str(tmp_path), studies=(study_analytic, stopped), stream=open("/dev/null", "w"))
    text = open(info.value.path).read()
    assert "Verdict: **INCOMPLETE**" in text and "Only 1 of the 2 studies finished" in text
    assert "Analytic suite" in text
    import json
    data = json.load(open(tmp_path / "results.json"))
    assert data["passed"] and not data["complete"] and len(data["studies"]) == 1
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


def test_quadrature_study_on_a_small_scene(monkeypatch):
    """The quadrature study's machinery on a 16^3 Marschner-Lobb grid seen by 8x8 rays: every
    rule at every step, the fronts, the times to reach each target and the table costs; its
    verdicts (reference converged, finite images) pass."""
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    from dvr_mi.validation.scenes import sensor
    small = study_quadrature.QuadratureScene("ml16", marschner_lobb_grid(16).astype(np.float32), (-1,) * 3, (1,) * 3,
                                             sensor("perspective_oblique", 8), sigma=40.0, top=1.0)
    monkeypatch.setattr(study_quadrature, "scenes", lambda mode: [small])
    r = study_quadrature.run("quick")
    assert r.passed, failed(r)
    assert set(r.data["fronts"]) == {f"ml16/{k}" for k in (*study_quadrature.TF_SHAPES, "absorption")}
    assert len(r.tables["time to reach"][1]) == 16 and len(r.tables["pre-integration tables"][1]) == 3
    # absorption only: volpath (Monte Carlo) converges, as 1/sqrt(spp) within the noise, and the
    # deterministic rules are far below it
    vp = r.data["fronts"]["ml16/absorption"]["volpath"]
    assert [p["param"] for p in vp] == [1, 4, 16] and vp[2]["rmse"] < 0.5 * vp[0]["rmse"]
    assert r.data["fronts"]["ml16/absorption"]["split"][0]["max_error"] < 1e-4 < vp[-1]["max_error"]
    entries, mib, build, rebuild = r.tables["pre-integration tables"][1][0][1:]
    assert 513 <= entries <= 1025 and mib == pytest.approx(16 * entries ** 2 / 2 ** 20) and rebuild > 0
    # the preintegrated rule beats the Riemann sum at the finest step on the smooth function
    front = r.data["fronts"]["ml16/smooth"]
    assert front["preintegrated"][-1]["max_error"] < front["riemann"][-1]["max_error"]
    # split at its loosest tolerance: every ray within 1e-4 on every transfer function, and on the
    # sharp one better than every other rule's best (both at float32's floor on the others)
    for shape in study_quadrature.TF_SHAPES:
        curves = r.data["fronts"][f"ml16/{shape}"]
        assert curves["split"][0]["max_error"] < 1e-4, (shape, curves["split"][0])
    curves = r.data["fronts"]["ml16/sharp"]
    best_other = min(p["max_error"] for rule in ("riemann", "preintegrated", "adaptive") for p in curves[rule])
    assert curves["split"][0]["max_error"] < best_other
    assert study_quadrature.time_to([(1.0, 1e-1), (2.0, 1e-3)], 1e-2) == (pytest.approx(np.sqrt(2.0)), True)
    assert study_quadrature.time_to([(1.0, 1e-1)], 1e-2) == (1.0, False)



def test_runner_on_a_dask_cluster_writes_the_same_verdicts(tmp_path):
    """`dvr-mi validate --scheduler`: the studies as tasks on a `dask scheduler` with two `dask
    worker` processes; the report names the workers' machine and gives the verdicts of a run
    here."""
    from conftest import dask_cli_cluster
    with dask_cli_cluster(tmp_path) as address:
        results, path, _ = run("quick", str(tmp_path / "out"), studies=(study_analytic,),
                               stream=open("/dev/null", "w"), scheduler=address)
    here, _, _ = run("quick", str(tmp_path / "here"), studies=(study_analytic,), stream=open("/dev/null", "w"))
    assert "Verdict: **PASS**" in open(path).read() and f"Dask workers at {address}" in open(path).read()
    assert [(c.name, c.passed) for c in results[0].checks] == [(c.name, c.passed) for c in here[0].checks]
