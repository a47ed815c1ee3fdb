"""Quadrature rules of the ``dvr`` integrator: where the steps of a ray segment go, and what one
step contributes (its effective extinction and colour).

A rule splits a :class:`dvr_mi.rules.steps.Segment` (the stretch [a, b] of a ray inside one medium, marched with
the step dx and the ray's jitter u) into n steps. For step k it gives (:meth:`dvr_mi.rules.riemann.RiemannRule.step`) a
:class:`dvr_mi.rules.steps.Step`: the position t_k where the step is shaded, its length h_k (steps tile the segment
exactly: sum h_k = b - a) and the interval [t_lo, t_hi] that must be empty for the step to be
skipped; :meth:`dvr_mi.rules.riemann.RiemannRule.optics` gives the step's extinction sigma_k and colour c_k, composited as
alpha_k = 1 - exp(-sigma_k h_k) with colour c_k (:mod:`dvr_mi.rules.compositing`); :meth:`dvr_mi.rules.riemann.RiemannRule.depth` the
optical depth sigma_k h_k alone (shadow rays). The marches (:mod:`dvr_mi.render.marches`) call only
these, with a rule-specific ``carry`` (what one step hands the next), so they do not change
shape per rule.

* ``riemann`` (:class:`dvr_mi.rules.riemann.RiemannRule`): the classical Riemann sum, one
  sample per step; the rule the others refine.
* ``preintegrated`` (:class:`dvr_mi.rules.preintegrated.rule.PreintegratedRule`): steps between
  consecutive data samples, each integrated exactly for data linear between its two samples
  (:mod:`dvr_mi.rules.preintegrated.tables`): one new sample per step, a 2-D table lookup for
  full steps, the exact integral for the clipped first and last steps.
* ``adaptive`` (:class:`dvr_mi.rules.adaptive.AdaptiveRule`): the pre-integrated step, refined by
  halving until an embedded estimate of its error (one step against two half steps) meets a
  tolerance.
* ``split`` (:class:`dvr_mi.rules.split.rule.SplitRule`): each step integrated over the pieces of
  the trilinear cells it crosses, with each piece's error bounded.

A rule builds what it reads of the scene's media in ``prepare(media, dx)``, before tracing, one
entry per medium, which the media keep (:meth:`dvr_mi.media.scene_media.SceneMedia.prepare_rule`)
and hand back per lane (:meth:`dvr_mi.media.scene_media.SceneMedia.each_prepared`); what later
renders may reuse goes in ``media.store`` (the integrator's :class:`dvr_mi.core.stores.FrameStore`).
:data:`RULES` names them for the ``quadrature`` parameter.
"""
from __future__ import annotations

from .adaptive import AdaptiveRule
from .preintegrated.rule import PreintegratedRule
from .riemann import RiemannRule
from .split.rule import SplitRule

#: Quadrature rules by the ``quadrature`` parameter of the ``dvr`` integrator.
RULES = {"riemann": RiemannRule, "preintegrated": PreintegratedRule, "adaptive": AdaptiveRule, "split": SplitRule}
