"""What a quadrature rule works on and gives back: the :class:`Segment` a march covers, each
:class:`Step` of it, and what a front-to-back march has :class:`Seen` when it reaches a step
(:mod:`dvr_mi.rules.quadrature` says how a rule uses them)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

#: A carry that holds no sample (never equal to a step index).
NO_SAMPLE = 0xFFFFFFFF


@dataclass
class Segment:
    """The stretch of a ray that one march covers: [a, b] along ``ray`` inside medium ``idx``,
    with the step dx and the ray's jitter u (Dr.Jit traverses it as loop state)."""
    ray: mi.Ray3f
    idx: mi.UInt32
    a: mi.Float
    b: mi.Float
    dx: mi.Float
    u: mi.Float

    def at(self, t):
        """The world point at ray parameter t."""
        return self.ray(t)


class StepRange(NamedTuple):
    """The steps of a segment a projection marches, [``first``, ``end``) (a brick's own, or all),
    and ``skip``, how it skips macrocells (a :class:`dvr_mi.rules.projection.ProjectionSkipping`;
    None: every step)."""
    first: object
    end: object
    skip: object = None


@dataclass
class Seen:
    """What a front-to-back march has seen when it reaches a step: the radiance L so far, the
    transmittance T in front of the step, and ``level``, the ray's radiance from a pilot pass
    (None without one). The adaptive and split rules' error budgets are relative to it. In an
    adjoint pass also ``rest`` (the radiance still to come from the step on, peeled), ``adjoint``
    ((mode, δL)). ``depth_left``: the optical depth after which the
    march stops (early ray termination; None: never), for a rule that can stop inside a step;
    ``shade``: the render's shading mode, for a rule that shades at its own nodes."""
    L: mi.Spectrum
    T: mi.Float
    level: object = None
    rest: object = None
    adjoint: object = None
    depth_left: object = None
    shade: object = None


@dataclass
class StepOptics:
    """What a rule gives of one step (:meth:`dvr_mi.rules.riemann.RiemannRule.optics`): its
    extinction ``sigma`` and colour ``colour``, the ``carry`` it hands the next step, ``tangent``
    (in an adjoint pass of a rule that propagates its own contributions, their forward-mode
    image; else None) and ``gradient``: (the field's gradient, the magnitude below which it
    counts as zero) at the step's shading point where the rule read it with the data (the
    precomputed texels: :meth:`dvr_mi.media.scene_media.SceneMedia.eval_with_gradient`), else
    None (the shading reads it)."""
    sigma: object
    colour: object
    carry: object
    tangent: object = None
    gradient: object = None


@dataclass
class Step:
    """Step k of a segment: shaded at t, of length h, skipped only where [lo, hi] is empty."""
    k: mi.UInt32
    t: mi.Float
    h: mi.Float
    lo: mi.Float
    hi: mi.Float


def step_optics(tau, C, h, alpha):
    """(sigma, colour) that composite like a step of length h with optical depth tau and emission
    C (seen from its front): sigma = tau / h, colour = C / alpha (0 where h or alpha is 0), for
    the rules that integrate a step whole.

    Worked numbers: tau = ln 2 over h = 0.5 with C = 0.25 gives sigma = 1.386 and, with
    alpha = 0.5, colour 0.5."""
    colour = dr.select(alpha > 0.0, C / dr.select(alpha > 0.0, alpha, 1.0), 0.0)
    return dr.select(h > 0.0, tau / dr.select(h > 0.0, h, 1.0), 0.0), colour
