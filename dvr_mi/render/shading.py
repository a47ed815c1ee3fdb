"""Sample shading: the colour a sample emits, given its classified colour.

The integrator calls the chosen mode once per sample (``shade(...) -> (emitted, sigma_t)``); the
mode is picked and prepared once per render, so a mode that is not used emits no code.

* ``emission``: the classical DVR model, the emitted colour is the classified colour c.
* ``phong``: the classical Phong model, C I_a k_a + C I_d k_d (N . L) + C I_s k_s (R . V)^n, with the
  scene's delta lights (directional, point, spot: their irradiance or intensity / r^2 is
  I_d = I_s at the sample), I_a from the constant environment or the ``ambient`` parameter,
  N = -grad f / |grad f| (pointing from dense to empty, as VTK), V towards the eye, R the
  reflection of L about N. Where |grad f| is below the field's flat threshold there is no normal:
  the sample is ambient-only (C I_a k_a), as in VTK with a zero normal. ``two_sided`` uses
  |N . L| (and flips N towards the light for R).

Optional gradient-opacity modulation (VTK's gradient opacity): sigma_t is multiplied by a
piecewise-linear function of |grad f| (``gradient_opacity`` = "g0 f0; g1 f1; ...").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import drjit as dr
import mitsuba as mi

from ..classification.knots import inverse_widths, piecewise_linear
from .lights import SceneLights


def parse_gradient_opacity(text):
    """'g0 f0; g1 f1; ...' -> (xs, ys), x = |gradient| (data units per world unit), f in [0, 1]."""
    rows = [r.split() for r in text.replace(",", " ").split(";") if r.strip()]
    try:
        pts = np.array(rows, dtype=np.float64)
    except ValueError:
        raise ValueError("dvr: parameter 'gradient_opacity' must be 'g f; g f; ...' (numbers), "
                         f"got '{text}'") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError("dvr: parameter 'gradient_opacity' needs points of 2 numbers 'g f; ...', "
                         f"got '{text}'")
    if np.any(np.diff(pts[:, 0]) < 0) or np.any((pts[:, 1] < 0) | (pts[:, 1] > 1)) or np.any(pts[:, 0] < 0):
        raise ValueError("dvr: parameter 'gradient_opacity': gradient magnitudes must be >= 0 and "
                         "sorted, factors in [0, 1]")
    return pts[:, 0].tolist(), pts[:, 1].tolist()


@dataclass
class ShadingParams:
    mode: str = "emission"
    gradient: str = "precomputed"
    ambient: object = None          # None: from the constant environment (else 1)
    k_ambient: float = 0.1
    k_diffuse: float = 0.7
    k_specular: float = 0.2
    shininess: float = 10.0
    two_sided: bool = True
    gradient_opacity: tuple = None  # (xs, ys) or None


class Emission:
    """Classical DVR: emitted colour = classified colour.

    Every shading mode is built once per render from its parameters, the scene, its media
    (:class:`dvr_mi.media.scene_media.SceneMedia`) and ``transmittance(p, d, dist, idx, active, u)``: the
    transmittance from p (in medium idx) along d over dist (inf: out of the scene) marched with
    the jitter u, which only shadow rays need. It is called per sample with the ray's
    :class:`dvr_mi.render.context.RayInputs` (its sampler and jitter: a ray's own state, not the
    mode's)."""

    needs_gradient = False
    lit = False                     # the colour is multiplied by a lighting factor (node_factors)

    def __init__(self, params: ShadingParams, scene, media, transmittance):
        self.params, self.media = params, media
        self.modulate = params.gradient_opacity is not None
        if self.modulate or self.needs_gradient:
            media.prepare_gradients(params.gradient)

    def gradient(self, idx, p, active, known=None):
        """(the field's gradient at p, its flat threshold): ``known`` where given (read with the
        data), else read now."""
        return known if known is not None else self.media.gradient(idx, p, self.params.gradient, active)

    def opacity(self, g):
        """The gradient-opacity factor of the extinction where the field's gradient is g."""
        xs, ys = self.params.gradient_opacity
        return piecewise_linear(dr.norm(g), xs, [[y] for y in ys], inverse_widths(xs))[0]

    def modulated(self, sigma, g):
        return sigma * self.opacity(g) if self.modulate else sigma

    def node_factors(self, idx, p, wo, wavelengths, active):
        """(F, G) at p, for a quadrature rule that shades its own nodes (``split``): the factor
        the classified colour is multiplied by (None: 1, this mode) and the gradient-opacity
        factor of the extinction (None: no gradient opacity)."""
        if not self.modulate:
            return None, None
        g, _ = self.gradient(idx, p, active)
        return None, self.opacity(g)

    def __call__(self, seg, p, sigma, colour, active, inputs=None, gradient=None):
        """(emitted colour, sigma_t) of the sample at the world point p of the segment ``seg``
        (its medium, its ray's direction and wavelengths; :class:`dvr_mi.rules.steps.Segment`)
        whose classification is (sigma, colour); ``inputs``: the ray's
        :class:`dvr_mi.render.context.RayInputs`; ``gradient``: (the field's gradient at p, its
        flat threshold) where the rule read it with the data (None: read here)."""
        if self.modulate:
            g, _ = self.gradient(seg.idx, p, active, gradient)
            sigma = self.modulated(sigma, g)
        return colour, sigma


class Phong(Emission):
    """The classical Phong model at each sample, with the scene's delta lights."""

    needs_gradient = True
    lit = True

    def __init__(self, params: ShadingParams, scene, media, transmittance):
        super().__init__(params, scene, media, transmittance)
        self.lights = SceneLights(scene)
        self.ambient = params.ambient

    def node_factors(self, idx, p, wo, wavelengths, active):
        F, g = self.lighting(idx, p, wo, wavelengths, active)
        return F, self.opacity(g) if self.modulate else None

    def ambient_light(self, wavelengths):
        if self.ambient is None:
            env = self.lights.environment
            if env is not None and env.class_name() == "ConstantBackgroundEmitter":
                return self.lights.ambient(wavelengths)
            return mi.Spectrum(1.0)
        return mi.Spectrum(self.ambient)

    def __call__(self, seg, p, sigma, colour, active, inputs=None, gradient=None):
        F, g = self.lighting(seg.idx, p, -seg.ray.d, seg.ray.wavelengths, active, gradient)
        return colour * F, self.modulated(sigma, g)

    def lighting(self, idx, p, wo, wavelengths, active, gradient=None):
        """(F, the field's gradient) at p: the factor the classified colour is multiplied by,
        k_a I_a + sum_lights I (k_d N . L + k_s (R . V)^n) (ambient only without a normal);
        ``gradient``: as :meth:`Emission.__call__`'s."""
        P = self.params
        g, floor = self.gradient(idx, p, active, gradient)
        norm = dr.norm(g)
        has_normal = active & (norm > floor) & dr.isfinite(norm)
        N = dr.select(has_normal, -g / dr.maximum(norm, 1e-30), 0.0)
        direct = mi.Spectrum(0.0)
        for light in self.lights.delta:
            L, _, E = self.lights.sample(light, p, wavelengths, has_normal)
            ndl = dr.dot(N, L)
            if P.two_sided:
                n_lit, cos = dr.select(ndl < 0, -N, N), dr.abs(ndl)
            else:
                n_lit, cos = N, dr.maximum(ndl, 0.0)
            R = 2.0 * dr.dot(n_lit, L) * n_lit - L
            spec = dr.power(dr.maximum(dr.dot(R, wo), 0.0), P.shininess)
            spec = dr.select(cos > 0, spec, 0.0)
            direct += E * (P.k_diffuse * cos + P.k_specular * spec)
        direct = dr.select(has_normal, direct, 0.0)
        return P.k_ambient * self.ambient_light(wavelengths) + direct, g


class SingleScatter(Emission):
    """Physically based single scattering: at each sample, the colour c (the albedo) times the
    in-scattered radiance sum_lights phase(wo, wi) L_light T(sample -> light), with the shadow
    transmittance marched through the media by the same quadrature (``transmittance``).
    Delta lights (directional, point, spot) are evaluated exactly; an environment is sampled,
    one direction per sample and per spp (Monte Carlo, converging with spp). No multiple
    scattering. Without lights the samples are black (nothing is traced)."""

    def __init__(self, params: ShadingParams, scene, media, transmittance):
        super().__init__(params, scene, media, transmittance)
        self.lights = SceneLights(scene)
        self.transmittance = transmittance
        self.phases = [m.phase_function() for m in self.media.media]

    def phase(self, idx, p, wo, wi, wavelengths, active, sampler):
        """phase(wo -> wi) of each lane's medium (Mitsuba's convention: mei.wi towards the eye)."""
        mei = dr.zeros(mi.MediumInteraction3f, dr.width(p))
        mei.p, mei.wi, mei.wavelengths = p, wo, wavelengths
        mei.sh_frame = mi.Frame3f(wo)
        pctx = mi.PhaseFunctionContext(sampler)
        out = mi.Float(0.0)
        for k, ph in enumerate(self.phases):
            sel = active & (idx == k) if len(self.phases) > 1 else mi.Bool(active)
            val, _ = ph.eval_pdf(pctx, mei, wi, sel)
            out = dr.select(sel, mi.Float(val[0] if dr.size_v(val) > 0 and not isinstance(val, mi.Float) else val), out)
        return out

    def __call__(self, seg, p, sigma, colour, active, inputs=None, gradient=None):
        idx, wo, wavelengths = seg.idx, -seg.ray.d, seg.ray.wavelengths
        if self.modulate:
            g, _ = self.gradient(idx, p, active, gradient)
            sigma = self.modulated(sigma, g)
        lit = active & dr.any(colour > 0)
        inscatter = mi.Spectrum(0.0)
        for light in self.lights.delta:
            wi, dist, E = self.lights.sample(light, p, wavelengths, lit)
            if mi.has_flag(light.flags(), mi.EmitterFlags.DeltaDirection):
                dist = mi.Float(dr.inf)
            T = self.transmittance(p, wi, dist, idx, lit, inputs.u)
            inscatter += self.phase(idx, p, wo, wi, wavelengths, lit, inputs.sampler) * E * T
        env = self.lights.environment
        if env is not None:
            it = dr.zeros(mi.Interaction3f, dr.width(p))
            it.p, it.wavelengths = p, wavelengths
            ds, weight = env.sample_direction(it, inputs.sampler.next_2d(lit), lit)
            ok = lit & (ds.pdf > 0)
            T = self.transmittance(p, ds.d, mi.Float(dr.inf), idx, ok, inputs.u)
            inscatter += dr.select(ok, self.phase(idx, p, wo, ds.d, wavelengths, ok, inputs.sampler) * mi.Spectrum(weight) * T, 0.0)
        return colour * inscatter, sigma


#: Shading modes by the ``shading`` parameter value of the ``dvr`` integrator.
SHADING_MODES = {"emission": Emission, "phong": Phong, "single_scatter": SingleScatter}
