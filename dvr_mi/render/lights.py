"""The scene's lights as the shading step sees them, resolved once per render.

Delta lights (``directional``, ``point``, ``spot``) give, at a point, a direction towards the
light, a distance and the incident radiance scale (irradiance, or intensity / r^2), all from the
emitter's own ``sample_direction``. The constant environment gives the ambient term I_a of the
Phong model; environments (constant or envmap) are also sampled by single scattering.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class SceneLights:
    def __init__(self, scene):
        self.delta = []
        self.environment = scene.environment()
        for e in scene.emitters():
            flags = e.flags()
            if mi.has_flag(flags, mi.EmitterFlags.DeltaDirection) or mi.has_flag(flags, mi.EmitterFlags.DeltaPosition):
                self.delta.append(e)

    def __len__(self):
        return len(self.delta)

    def ambient(self, wavelengths):
        """Radiance of a constant environment (the Phong I_a), else 0."""
        env = self.environment
        if env is None or env.class_name() != "ConstantBackgroundEmitter":
            return mi.Spectrum(0.0)
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0, 0, 1)
        si.wavelengths = wavelengths
        return mi.Spectrum(env.eval(si))

    def sample(self, light, p, wavelengths, active):
        """(direction to the light, distance, incident radiance) at world points p."""
        it = dr.zeros(mi.Interaction3f)
        it.p = p
        it.wavelengths = wavelengths
        ds, weight = light.sample_direction(it, mi.Point2f(0.5, 0.5), active)
        return ds.d, ds.dist, mi.Spectrum(weight)


def set_lights(scene, background, direction):
    """Set the scene's constant environment to the linear grey ``background`` and point its
    directional lights along ``direction`` (the way the light travels, world axes; normalised
    here): what the viewer's background and light controls change, in its own scene and in
    each brick's."""
    params = mi.traverse(scene)
    constant = {e.id() for e in scene.emitters() if e.class_name() == "ConstantBackgroundEmitter"}
    for k in params.keys():
        if k.endswith("radiance.value") and k.split(".")[0] in constant:
            params[k] = type(params[k])(background)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    other = [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0]
    for e in scene.emitters():
        key = f"{e.id()}.to_world"
        if e.class_name() == "DirectionalEmitter" and key in params:
            params[key] = mi.Transform4f(mi.ScalarTransform4f().look_at([0, 0, 0], d.tolist(), other))
    params.update()
