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


def reference(grid, o, d):
    """Per ray (max, min, mean) of the trilinear interpolant along it in the box, in float64:
    between the planes through voxel centres it is a cubic in t, fitted through four of its
    values, its extremes at the ends and its derivative's roots, its mean by its integral."""
    field = GridField(grid, (-1, -1, -1), (1, 1, 1))
    t0, t1 = box_interval(o, d, field.lo, field.hi)
    planes = field.planes()
    out = []
    for k in range(len(o)):
        cuts = [t0[k], t1[k]]
        for a in range(3):
            if d[k, a] != 0:
                t = (planes[a] - o[k, a]) / d[k, a]
                cuts += list(t[(t > t0[k]) & (t < t1[k])])
        cuts = np.sort(cuts)
        hi, lo, total = -np.inf, np.inf, 0.0
        for a, b in zip(cuts[:-1], cuts[1:]):
            if b <= a:
                continue
            ts = np.linspace(a, b, 4)
            poly = np.polyfit(ts - a, field.value(o[k] + ts[:, None] * d[k]), 3)
            turns = [r.real for r in np.roots(np.polyder(poly)) if abs(r.imag) < 1e-12 and 0 < r.real < b - a]
            vals = np.polyval(poly, np.array([0.0, b - a] + turns))
            hi, lo = max(hi, vals.max()), min(lo, vals.min())
            total += np.polyval(np.polyint(poly), b - a)
        out.append((hi, lo, total / (t1[k] - t0[k])))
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


def test_projections_need_one_tfmedium_and_have_no_adjoint():
    hetero = mi.load_dict({"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4,
                                                                                        "height": 4}},
                           "cube": {"type": "cube", "bsdf": {"type": "null"},
                                    "interior": {"type": "homogeneous", "sigma_t": 1.0}}})
    integrator = mi.load_dict({"type": "dvr", "blend": "maximum"})
    with pytest.raises(ValueError, match=r"blend 'maximum' projects the data of one tfmedium.*'HomogeneousMedium'"):
        integrator.prepare_context(hetero, hetero.sensors()[0])
    with pytest.raises(NotImplementedError, match=r"blend 'maximum' is not differentiable"):
        integrator.check_differentiable()
