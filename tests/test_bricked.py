"""dvr_mi.distributed.bricked on a Dask LocalCluster of 2 worker processes and on a cluster started as users
start one (``dask scheduler``, two ``dask worker`` processes on 127.0.0.1): resident bricks give
frames equal to single renders after camera, transfer-function and integrator changes without
loading a brick twice, each brick returns only the pixels it met, a worker killed during an orbit
leaves every frame exact."""
import os
import subprocess
import sys
import time

import cloudpickle
import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.distributed.bricked import BrickedRenderer
from dvr_mi.render.camera import orbit_angles, orbit_camera
from dvr_mi.distributed.cluster import DistributedRenderError, dask_client
from dvr_mi.distributed.resident import loads, render_resident

from conftest import dask_cli_cluster, float32_rtol
from test_distributed import SAMPLES, assert_same, write_scene

cloudpickle.register_pickle_by_value(sys.modules[__name__])     # the wrappers below run in the workers

OTHER_TF = "0 0 0 0 0; 0.3 0.2 1 0.4 0.3; 0.7 1 0.3 0.1 0.1; 1 1 1 1 0"
THIRD_TF = "0 0 0 0 0; 0.5 1 0.2 0.2 0.5; 1 0 0 0 0"


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2) as c:
        yield c


def reference(path, angle=None, tf=None, spp=1, seed=0, defines=None, **integrator):
    """The single render of the scene (``defines``: its XML defaults) with the same changes (the
    test scene's integrator parameters, then ``integrator``'s)."""
    scene = mi.load_file(path, **(defines or {}))
    if angle:
        orbit_camera(scene, angle)
    if tf is not None:
        next(s.interior_medium() for s in scene.shapes() if s.interior_medium()).set_transfer_function(tf)
    params = {"type": "dvr", "jitter": False, "termination": 1.0, "shading": "emission", **integrator}
    return np.array(mi.render(scene, integrator=mi.load_dict(params), spp=spp, seed=seed), np.float64)[..., :3]


def test_resident_frames_equal_single_renders_without_reloading(tmp_path, client):
    path = write_scene(tmp_path)
    with BrickedRenderer(path, 5, client) as r:
        assert_same(r.render(), reference(path))
        r.set_camera(angle=1.0)
        assert_same(r.render(), reference(path, angle=1.0))
        r.set_transfer_function(OTHER_TF)
        assert_same(r.render(), reference(path, angle=1.0, tf=OTHER_TF))
        r.set_integrator(step_size=0.37)                      # 21 sqrt(3) / 0.37: 99 samples a ray at most
        assert_same(r.render(), reference(path, angle=1.0, tf=OTHER_TF, step_size=0.37), samples=99)
        r.set_integrator(step_size=None, quadrature="split", tolerance=1e-3)
        assert_same(r.render(), reference(path, angle=1.0, tf=OTHER_TF, quadrature="split", tolerance=1e-3))
        r.set_integrator(quadrature="preintegrated", tolerance=None)
        assert_same(r.render(), reference(path, angle=1.0, tf=OTHER_TF, quadrature="preintegrated"))
        r.set_camera()
        r.set_transfer_function(None)
        r.set_integrator(quadrature=None, tolerance=None, compositing="back_to_front")
        assert_same(r.render(), reference(path, compositing="back_to_front"))
        # back to the other function; then to the scene's and a third, with no frame between
        r.set_transfer_function(OTHER_TF)
        assert_same(r.render(), reference(path, tf=OTHER_TF, compositing="back_to_front"))
        r.set_transfer_function(None)
        r.set_transfer_function(THIRD_TF)
        assert_same(r.render(), reference(path, tf=THIRD_TF, compositing="back_to_front"))
        counts = {}
        for per_worker in client.run(loads, r.prefix).values():
            counts.update(per_worker)
        assert sorted(counts) == sorted(r.prefix + str(k) for k in range(6)) and set(counts.values()) == {1}


def test_each_brick_returns_only_the_pixels_it_met(tmp_path, client):
    path = write_scene(tmp_path, origin="30, 20, 25")
    with BrickedRenderer(path, 8, client) as r:
        (pieces,) = r.pieces()
    H, W = pieces[-1].pixels.shape[:2]
    areas = [p.pixels.shape[0] * p.pixels.shape[1] / (H * W) for p in pieces[:-1] if p.pixels is not None]
    assert max(areas) < 0.6 and sum(areas) < 3.0, areas           # 8 bricks, not 8 frames (measured 2.5)


def test_samples_per_pixel_with_jitter_equal_a_single_renders_passes(tmp_path, client):
    path = write_scene(tmp_path)
    with BrickedRenderer(path, 4, client, seed=3) as r:
        r.set_integrator(jitter=True)
        img = r.render(spp=2)
    ref = np.mean([reference(path, jitter=True, seed=3 * 2 + p) for p in range(2)], axis=0)
    assert_same(img, ref)
    assert np.abs(ref - reference(path)).max() > 1e-4             # the jitter did move the samples


def kill_once(marker, *args):
    """Kill this worker process the first time it renders a frame (not a load)."""
    if args[5] is not None and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return render_resident(*args)


def test_a_worker_killed_during_an_orbit_leaves_every_frame_exact(tmp_path, client):
    path = write_scene(tmp_path)
    marker = str(tmp_path / "killed")
    with BrickedRenderer(path, 4, client, task=lambda *a: kill_once(marker, *a)) as r:
        for angle in orbit_angles(3):
            r.set_camera(angle=angle)
            assert_same(r.render(), reference(path, angle=angle))
    assert os.path.exists(marker)                                  # a worker did die


#: Render seconds the next test's bricks report (brick index -> seconds): the two dealt to one
#: worker cost 30 times the other two.
SLOW_BRICKS = {0: 0.3, 3: 0.3, 1: 0.01, 2: 0.01}


def timed_as_slow(*args):
    """render_resident, each brick's piece reporting the seconds of :data:`SLOW_BRICKS`."""
    from dataclasses import replace
    out = render_resident(*args)
    if hasattr(out, "seconds"):
        out = replace(out, seconds=SLOW_BRICKS.get(int(args[0].rsplit("-", 1)[1]), 0.0))
    return out


def held_keys(prefix, dask_worker=None):
    from dvr_mi.distributed.resident import held_by
    return sorted(k for k in held_by(dask_worker).bricks if k.startswith(prefix))


def test_bricks_swapped_between_workers_by_their_times_keep_frames_exact(tmp_path, client):
    """The checkerboard deals bricks 0 and 3 to one worker, 1 and 2 to the other: with 0 and 3
    reported 30 times slower, a swap evens the workers' times (0.31 s each), each worker keeps two
    bricks and holds only the bricks now homed there, and the frames stay the single renders."""
    path = write_scene(tmp_path)
    with BrickedRenderer(path, 4, client, task=timed_as_slow) as r:
        homes = dict(r.homes)
        assert homes[0] == homes[3] != homes[1] == homes[2]
        for angle in (0.0, 0.1, 0.2, 0.3):
            r.set_camera(angle=angle)
            assert_same(r.render(), reference(path, angle=angle))
        assert r.balance_moves == 2
        by_worker = {}
        for k, w in r.homes.items():
            by_worker.setdefault(w, []).append(k)
        assert sorted(round(sum(SLOW_BRICKS.get(k, 0.0) for k in ks), 6) for ks in by_worker.values()) == [0.31, 0.31]
        held = client.run(held_keys, r.prefix)                       # (the background, no voxels, may stay)
        for w, ks in by_worker.items():
            assert set(held[w]) - {r.prefix + "4"} == {r.prefix + str(k) for k in ks if k != 4}


def test_cli_bricked_orbit_on_a_scheduler_and_two_workers(tmp_path):
    """`dask scheduler` and two `dask worker` processes, as users start them: `dvr-mi render
    --bricks 4 --orbit 2 --scheduler ADDRESS` gives the single renders' frames."""
    path = write_scene(tmp_path)
    with dask_cli_cluster(tmp_path) as address:
        out = tmp_path / "orbit.exr"
        run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", path, "-o", str(out), "--bricks", "4",
                              "--orbit", "2", "--scheduler", address], capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
    from dvr_mi.cli import numbered
    for i, angle in enumerate(orbit_angles(2)):
        written = np.asarray(mi.Bitmap(numbered(str(out), i)), np.float64)
        assert_same(written, reference(path, angle=angle))


def test_bricks_of_a_zarr_volume_equal_the_single_render(tmp_path, client):
    """The scene's volume as a chunked, compressed Zarr array: each brick reads its region's
    chunks; the composite is the single render of the same file."""
    import zarr
    from dvr_mi.volumes.marschner_lobb import marschner_lobb_grid
    path = write_scene(tmp_path)
    data = marschner_lobb_grid(21).astype(np.float32)
    a = zarr.create_array(str(tmp_path / "ml.zarr"), shape=data.shape, chunks=(8, 8, 8), dtype="float32")
    a[:] = data
    zpath = tmp_path / "zarr_scene.xml"
    zpath.write_text(open(path).read().replace("ml.npy", "ml.zarr"))
    with BrickedRenderer(str(zpath), 6, client) as r:
        assert_same(r.render(), reference(str(zpath)))
    assert_same(reference(str(zpath)), reference(path))


HOARD = []


def hoard_memory(*args):
    """A brick's frame task that needs more memory than its worker may use (its nanny restarts
    the worker)."""
    if args[5] is None:
        return render_resident(*args)
    HOARD.append(np.ones(100_000_000))                      # 800 MB, resident
    time.sleep(5)


def test_a_brick_over_every_workers_memory_fails_instead_of_waiting_forever(tmp_path):
    """Each frame task outgrows its worker's memory_limit, so nannies restart the workers: the
    frame fails naming a brick (or the background, whichever task lost its worker a fourth time
    first) and the cause (left to Dask, the pinned tasks waited forever)."""
    path = write_scene(tmp_path)
    with dask_client(workers=2, memory_limit="400MiB") as c, BrickedRenderer(path, 2, c, task=hoard_memory) as r:
        with pytest.raises(DistributedRenderError, match=r"(brick \d .*|the background), pass 0: its worker died 4 "
                                                         r"times \(a worker over its memory_limit is restarted"):
            r.render()


def test_cli_bricked_sweep_frames_equal_single_renders(tmp_path, client):
    """`--bricks 3 --sweep density=1,2.5`: the bricks loaded once per value, each frame the
    single render of that value."""
    path = write_scene(tmp_path)
    out = tmp_path / "sweep.exr"
    run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", path, "-o", str(out), "--bricks", "3",
                          "--sweep", "density=1,2.5", "--scheduler", client.scheduler.address],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    from dvr_mi.cli import named
    for density in ("1", "2.5"):                                  # sweep_density-2.5.exr
        written = np.asarray(mi.Bitmap(named(str(out), "density", density)), np.float64)
        assert_same(written, reference(path, defines={"density": density}))


def test_cli_bricked_orbit_of_a_scene_without_a_volume_file_renders_it_whole(tmp_path, client):
    """A medium defined in the scene has nothing to split: `--bricks 2 --orbit 2` says so and
    renders the orbit whole, as `--bricks 2` alone does."""
    scene = os.path.join(os.path.dirname(__file__), "..", "scenes", "constant_cube.xml")
    out = tmp_path / "cube.exr"
    run = subprocess.run([sys.executable, "-m", "dvr_mi.cli", "render", scene, "-o", str(out), "--bricks", "2",
                          "--orbit", "2", "-D", "res=16", "--scheduler", client.scheduler.address],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "no tfmedium volume file to split into bricks" in run.stderr and "rendered whole" in run.stderr
    from dvr_mi.cli import numbered
    assert all(os.path.exists(numbered(str(out), i)) for i in range(2))


@pytest.mark.parametrize("quadrature", ["riemann", "split"])
def test_projections_and_cuts_bricked_equal_single(tmp_path, client, quadrature):
    """Every blend mode, a clipping plane and a crop box (in the whole volume's fractions, not a
    brick's) over 5 bricks: a projection's parts reduce (max, min, sums), the isosurface's first
    hit and the cut composite's parts composite 'over'; each frame
    equals the single render to float32 round-off (the average: the data's integral and length
    summed in another grouping; the colours of the values float64 against float32). Through a
    window a value's round-off (1e-6 at most for data in [0, 1]) is scaled by 1 / (hi - lo) and
    compared absolutely: near black the relative error of a grey is that of a difference."""
    path = write_scene(tmp_path)
    plane = "10.5 10.5 10.5 1 0.4 -0.2"
    cases = [dict(blend="maximum"), dict(blend="minimum"), dict(blend="average"),
             dict(blend="maximum", window="0.2 0.9"), dict(blend="additive"), dict(blend="additive", window="0 3"),
             dict(blend="isosurface", iso_values="0.5 0.8", shading="phong"),
             dict(blend="maximum", clip_planes=plane), dict(clip_planes=plane),
             dict(crop="0.1 0.2 0 0.9 1 0.7"), dict(blend="average", crop="0.1 0.2 0 0.9 1 0.7")]
    with BrickedRenderer(path, 5, client) as r:
        for case in cases:
            r.set_integrator(**{**{k: None for k in ("blend", "window", "iso_values", "clip_planes", "crop")},
                                "quadrature": quadrature, "shading": "emission", **case})
            img, ref = r.render(), reference(path, quadrature=quadrature, **case)
            if "window" in case:
                lo, hi = (float(v) for v in case["window"].split())
                assert np.abs(img - ref).max() <= 1e-6 / (hi - lo), case
            elif case.get("blend") == "isosurface":
                # a hit's t is (iso - s0) / (s1 - s0) of two samples, each interpolated in a brick's
                # own voxel frame: where a ray grazes the surface (s1 - s0 small) their round-off
                # moves the hit and Phong's highlight (measured 1.4e-4 on 4 of 1280 pixels)
                err = np.abs(img - ref) / np.maximum(np.abs(ref), 1e-4)
                assert err.max() <= 1e-3 and np.mean(err > float32_rtol(SAMPLES)) <= 0.01, case
            else:
                assert_same(img, ref)
            if case.get("blend") in ("maximum", "average", "isosurface"):
                assert np.abs(ref - reference(path, quadrature=quadrature)).max() > 0.05    # not the composite


def test_bricked_iso_values_checked_against_the_whole_volume(tmp_path, client):
    path = write_scene(tmp_path)
    with BrickedRenderer(path, 3, client) as r:
        r.set_integrator(blend="isosurface", iso_values="0.5 7")
        with pytest.raises(DistributedRenderError, match=r"'iso_values': 7 outside the data's range \[0.00127327, 0.998882\]"):
            r.render()
