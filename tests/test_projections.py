"""dvr's projections (blend ``maximum``, ``minimum``, ``average``) against the float64 trilinear
interpolant of the same grid: ``split`` exact, ``riemann`` sampled."""
import numpy as np
import pytest
import mitsuba as mi

from dvr_mi.validation.reference_integrator import GridField
from dvr_mi.validation.references import box_interval
from dvr_mi.validation.rays import render_rays
from dvr_mi.validation.scenes import grid_volume

N = 20
LO, HI = -0.5, 1.2          # the colour runs linearly over [LO, HI], beyond the data's range
#: colour r = g = b = (x - LO) / (HI - LO), so a pixel gives back its value; two control points:
#: classified in arithmetic, exactly
TF = f"{LO} 0 0 0 1; {HI} 1 1 1 1"
BACKGROUND = 0.25


def gaussians():
    """A sum of three Gaussians sampled at the voxel centres of [-1, 1]^3 (N^3), (Z, Y, X)."""
    c = (np.arange(N) + 0.5) / N * 2.0 - 1.0
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    bumps = [((0.3, -0.2, 0.1), 0.35, 1.0), ((-0.4, 0.35, -0.3), 0.25, 0.7), ((0.1, 0.4, 0.5), 0.2, -0.4)]
    return sum(w * np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / (2 * s * s))
               for (cx, cy, cz), s, w in bumps)


def scene(grid):
    return mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": BACKGROUND},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "tfmedium", "data": grid_volume(grid), "transfer_function": TF}}})


def rays(n=400, seed=1):
    """Oblique rays from outside the volume through its inner part."""
    rng = np.random.default_rng(seed)
    target = rng.uniform(-0.6, 0.6, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return target - 3.0 * d, d


def cubics_along(field, o, d, iso=0.0):
    """Per ray, its stretches in the box between the planes through voxel centres, front to back,
    each (start, length, the cubic in t - start that the float64 trilinear interpolant less
    ``iso`` is there, fitted through four of its values)."""
    t0, t1 = box_interval(o, d, field.lo, field.hi)
    planes = field.planes()
    for k in range(len(o)):
        cuts = [t0[k], t1[k]]
        for a in range(3):
            if d[k, a] != 0:
                t = (planes[a] - o[k, a]) / d[k, a]
                cuts += list(t[(t > t0[k]) & (t < t1[k])])
        cuts = np.sort(cuts)
        stretches = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            if b > a:
                ts = np.linspace(a, b, 4)
                stretches.append((a, b - a, np.polyfit(ts - a, field.value(o[k] + ts[:, None] * d[k]) - iso, 3)))
        yield stretches


def reference(grid, o, d):
    """Per ray (max, min, mean) of the trilinear interpolant along it in the box, in float64:
    a cubic on each stretch (:func:`cubics_along`), its extremes at the ends and its
    derivative's roots, its mean by its integral."""
    field = GridField(grid, (-1, -1, -1), (1, 1, 1))
    out = []
    for stretches in cubics_along(field, o, d):
        hi, lo, total, whole = -np.inf, np.inf, 0.0, 0.0
        for a, length, poly in stretches:
            turns = [r.real for r in np.roots(np.polyder(poly)) if abs(r.imag) < 1e-12 and 0 < r.real < length]
            vals = np.polyval(poly, np.array([0.0, length] + turns))
            hi, lo = max(hi, vals.max()), min(lo, vals.min())
            total, whole = total + np.polyval(np.polyint(poly), length), whole + length
        out.append((hi, lo, total / whole))
    return np.array(out)


def projected(blend, quadrature, o, d, step=None):
    integrator = {"type": "dvr", "blend": blend, "quadrature": quadrature}
    if step is not None:
        integrator["step_size"] = step
    rgb = render_rays(scene(gaussians()), o, d, integrator=mi.load_dict(integrator))
    return LO + rgb[:, 0] * (HI - LO)


@pytest.fixture(scope="module")
def truth():
    o, d = rays()
    return o, d, reference(gaussians(), o, d)


@pytest.mark.parametrize("blend, column", [("maximum", 0), ("minimum", 1), ("average", 2)])
def test_split_projections_are_the_interpolants_own(truth, blend, column):
    """Exact per ray to the float32 colour the value comes back through (1e-6 of the range)."""
    o, d, ref = truth
    got = projected(blend, "split", o, d)
    assert np.max(np.abs(got - ref[:, column])) < 1e-6 * (HI - LO) + 1e-6


def test_riemann_samples_miss_the_maximum_between_them(truth):
    """The peers' sampled projection at one voxel: below the true maximum on most rays (never
    above it, beyond rounding), by a measurable amount (docs/accuracy.md reports it)."""
    o, d, ref = truth
    miss = ref[:, 0] - projected("maximum", "riemann", o, d, step=2.0 / N)
    assert miss.min() > -1e-6
    assert miss.max() > 1e-3 and np.mean(miss > 1e-6) > 0.5


def test_rays_that_miss_the_volume_see_the_background():
    o, d = np.array([[3.0, 3.0, 3.0]]), np.array([[1.0, 0.0, 0.0]])
    for blend in ("maximum", "minimum", "average"):
        rgb = render_rays(scene(gaussians()), o, d, integrator=mi.load_dict({"type": "dvr", "blend": blend}))
        assert np.allclose(rgb, BACKGROUND)


@pytest.mark.parametrize("props, match", [
    ({"blend": "brightest"}, r"parameter 'blend' is 'brightest'; allowed values: 'composite', 'maximum', 'minimum', 'average'"),
    ({"blend": "maximum", "quadrature": "preintegrated"}, r"'blend'.*'maximum' takes quadrature 'riemann' "
                                                          r"\(sampled\) or 'split' \(exact\), got quadrature 'preintegrated'"),
])
def test_bad_blend_settings_are_refused_by_name(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "dvr", **props})


def test_projections_need_one_tfmedium_and_the_others_have_no_adjoint():
    hetero = mi.load_dict({"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4,
                                                                                        "height": 4}},
                           "cube": {"type": "cube", "bsdf": {"type": "null"},
                                    "interior": {"type": "homogeneous", "sigma_t": 1.0}}})
    integrator = mi.load_dict({"type": "dvr", "blend": "maximum"})
    with pytest.raises(ValueError, match=r"blend 'maximum' projects the data of one tfmedium.*'HomogeneousMedium'"):
        integrator.prepare_context(hetero, hetero.sensors()[0])
    integrator.check_differentiable()                               # the maximum has its adjoint
    for blend, extra in (("average", {}), ("additive", {}), ("isosurface", {"iso_values": "0.5"})):
        with pytest.raises(NotImplementedError, match=rf"blend '{blend}' is not differentiable \(it has no adjoint "
                                                      r"pass\); gradients: blend 'composite', 'maximum' or 'minimum'"):
            mi.load_dict({"type": "dvr", "blend": blend, **extra}).check_differentiable()


# -- isosurfaces --------------------------------------------------------------------------------
RADIUS, CENTRE = 0.55, (0.08, -0.05, 0.03)


def sphere_distance():
    """The signed distance to a sphere, sampled at the voxel centres of [-1, 1]^3 (N^3)."""
    c = (np.arange(N) + 0.5) / N * 2.0 - 1.0
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.sqrt((x - CENTRE[0]) ** 2 + (y - CENTRE[1]) ** 2 + (z - CENTRE[2]) ** 2) - RADIUS


def first_root(grid, o, d, iso):
    """Per ray the first t where the float64 trilinear interpolant reaches ``iso`` (inf: none),
    the first root of its cubics (:func:`cubics_along`)."""
    out = np.full(len(o), np.inf)
    for k, stretches in enumerate(cubics_along(GridField(grid, (-1, -1, -1), (1, 1, 1)), o, d, iso)):
        for a, length, poly in stretches:
            roots = sorted(r.real for r in np.roots(poly) if abs(r.imag) < 1e-9 and -1e-12 <= r.real <= length + 1e-12)
            if roots:
                out[k] = a + roots[0]
                break
    return out


def iso_distances(quadrature, o, d, iso=0.0, step=None):
    """Each ray's hit distance (:meth:`dvr_mi.render.projections.Projector.iso_hit`)."""
    import drjit as dr
    from dvr_mi.render.context import RayInputs
    from dvr_mi.validation.rays import as_traced
    props = {"type": "dvr", "blend": "isosurface", "iso_values": str(iso), "quadrature": quadrature, "jitter": False}
    if step is not None:
        props["step_size"] = step
    integrator, sc = mi.load_dict(props), scene(sphere_distance())
    ctx = integrator.prepare_context(sc)
    o32, d32 = as_traced(o, d)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o32[:, i]) for i in range(3)]), mi.Vector3f(*[mi.Float(d32[:, i]) for i in range(3)]))
    hit, _ = integrator.projector.iso_hit(ctx, ray, RayInputs(None, dr.zeros(mi.Float, len(o))), mi.Bool(True))
    return np.array(hit.t, np.float64), o32.astype(np.float64), d32.astype(np.float64)


def test_split_finds_the_interpolants_first_root():
    """The hit of the sphere's distance field (iso 0): within 1e-5 voxels of the float64
    interpolant's first root along the same (float32) ray; riemann at one voxel, between samples
    (and missing the grazing rays whose data dip across the value between two samples)."""
    o, d = rays(300, seed=5)
    t, o32, d32 = iso_distances("split", o, d)
    ref = first_root(sphere_distance(), o32, d32, 0.0)
    voxel = 2.0 / N
    assert np.array_equal(np.isfinite(t), np.isfinite(ref)) and np.isfinite(ref).sum() > 150
    hit = np.isfinite(ref)
    assert np.max(np.abs(t[hit] - ref[hit])) < 1e-5 * voxel
    sampled, _, _ = iso_distances("riemann", o, d, step=voxel)
    found = np.isfinite(sampled[hit])               # a grazing ray may dip in and out between samples
    miss = np.abs(sampled[hit][found] - ref[hit][found]) / voxel
    assert found.mean() > 0.9 and 1e-4 < miss.max() < 1.0        # a line between samples, a voxel apart


def test_isosurface_settings_are_refused_by_name():
    with pytest.raises(Exception, match=r"parameter 'iso_values' is required with blend 'isosurface'"):
        mi.load_dict({"type": "dvr", "blend": "isosurface"})
    with pytest.raises(Exception, match=r"parameter 'iso_values' applies to blend 'isosurface', got blend 'maximum'"):
        mi.load_dict({"type": "dvr", "blend": "maximum", "iso_values": "0.5"})
    with pytest.raises(Exception, match=r"parameter 'iso_values': one or more finite data values"):
        mi.load_dict({"type": "dvr", "blend": "isosurface", "iso_values": "half"})
    integrator = mi.load_dict({"type": "dvr", "blend": "isosurface", "iso_values": "0 5"})
    with pytest.raises(ValueError, match=r"parameter 'iso_values': 5 outside the data's range \[-0\.5\d*, "):
        integrator.prepare_context(scene(sphere_distance()))


# -- additive and the window ----------------------------------------------------------------------
def test_additive_is_the_background_through_the_optical_depth_and_a_window_greys_it():
    """A constant cube of extinction 1.3 seen straight through (length 2): the background times
    exp(-2.6); through the window 0 .. 4, the grey 2.6 / 4. The projections' values grey alike."""
    cube = mi.load_dict({"type": "scene", "env": {"type": "constant", "radiance": BACKGROUND},
                         "cube": {"type": "cube", "bsdf": {"type": "null"},
                                  "interior": {"type": "tfmedium", "data": grid_volume(np.full((4, 4, 4), 0.5)),
                                               "transfer_function": "0 0.8 0.8 0.8 1.3; 1 0.8 0.8 0.8 1.3"}}})
    o = np.array([[0.1, -0.2, 4.0], [0.3, 0.4, 4.0]])
    d = np.array([[0.0, 0.0, -1.0]] * 2)
    for quadrature in ("riemann", "split"):
        xray = render_rays(cube, o, d, integrator=mi.load_dict({"type": "dvr", "blend": "additive",
                                                                "quadrature": quadrature, "jitter": False}))
        assert np.allclose(xray, BACKGROUND * np.exp(-2.6), rtol=1e-5, atol=0)
        windowed = render_rays(cube, o, d, integrator=mi.load_dict({"type": "dvr", "blend": "additive", "window": "0 4",
                                                                    "quadrature": quadrature, "jitter": False}))
        assert np.allclose(windowed, 2.6 / 4.0, rtol=1e-5, atol=0)
    o, d = rays(50)
    ref = reference(gaussians(), o, d)[:, 0]
    integrator = mi.load_dict({"type": "dvr", "blend": "maximum", "quadrature": "split", "window": "0 0.8"})
    got = render_rays(scene(gaussians()), o, d, integrator=integrator)[:, 0]
    assert np.allclose(got, np.clip(ref / 0.8, 0.0, 1.0), atol=1e-6)


@pytest.mark.parametrize("props, match", [
    ({"blend": "maximum", "window": "1 0"}, r"parameter 'window': 'lo hi', two finite numbers with lo < hi"),
    ({"blend": "additive", "window": "0"}, r"parameter 'window': 'lo hi'"),
    ({"window": "0 1"}, r"parameter 'window' applies to blends maximum, minimum, average and additive, "
                        r"got blend 'composite'"),
])
def test_bad_windows_are_refused_by_name(props, match):
    with pytest.raises(Exception, match=match):
        mi.load_dict({"type": "dvr", **props})


def test_the_isosurfaces_normal_is_the_spheres():
    """At each hit of the sphere's distance field, the normal the shading reads (the negated,
    normalised gradient of the data: precomputed central differences, trilinearly interpolated)
    against the sphere's inward normal: within 1 degree on this 20^3 grid (measured 0.42)."""
    o, d = rays(300, seed=5)
    t, o32, d32 = iso_distances("split", o, d)
    hit = np.isfinite(t)
    p = o32[hit] + t[hit, None] * d32[hit]
    sc = scene(sphere_distance())
    ctx = mi.load_dict({"type": "dvr", "blend": "isosurface", "iso_values": "0", "quadrature": "split",
                        "shading": "phong"}).prepare_context(sc)
    g, _ = ctx.media.gradient(mi.UInt32(0), mi.Point3f(*[mi.Float(p[:, i]) for i in range(3)]), "precomputed",
                              mi.Bool(True))
    normal = -np.stack([np.array(g[i], np.float64) for i in range(3)], 1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    inward = -(p - np.array(CENTRE)) / np.linalg.norm(p - np.array(CENTRE), axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.sum(normal * inward, axis=1), -1.0, 1.0)))
    assert hit.sum() > 150 and angle.max() < 1.0, angle.max()


def test_the_isosurfaces_skipping_changes_no_pixel():
    """The isosurface skips the macrocells whose data range holds no iso value (riemann: from the
    cell's last sample on, split: to just before the cell's exit): the image
    with and without is the same, bit for bit (macrocells of 2 voxels, so that most rays cross
    cells without the iso values before their hit)."""
    o, d = rays(600)

    def render(props):
        return render_rays(scene(sphere_distance()), o, d, integrator=mi.load_dict({"type": "dvr", "jitter": False,
                                                                                    **props}))
    for quadrature in ("riemann", "split"):
        iso = {"blend": "isosurface", "iso_values": "0 0.3", "macrocell_size": 2, "quadrature": quadrature}
        assert np.array_equal(render(iso), render({**iso, "empty_space_skipping": False})), quadrature
