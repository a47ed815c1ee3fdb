"""The marches of the ``dvr`` integrator: one ray segment in one medium, step by step, with the
context's quadrature rule (:mod:`dvr_mi.rules.quadrature`).

* :func:`march_front_to_back`: 'over' (classical front-to-back compositing, with early ray
  termination); the same body serves the primal pass and the adjoint replay.
* :func:`march_back_to_front`: 'under', from the far end of the segment to its near end.
* :func:`optical_depth`: the optical depth alone (shadow rays).

Each takes the prepared :class:`dvr_mi.render.context.RenderContext` (read only), the ray's
:class:`dvr_mi.render.context.RayInputs` and a :class:`dvr_mi.rules.steps.Segment`, and returns named
state (:class:`Radiance`), never a tuple.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from ..media.bricks import owned_segment, owned_steps
from ..rules.compositing import PRIMAL, Pass, alpha_from_optical_depth, compensated, least, over, over_adjoint, propagate, under
from ..core.constants import SHADOW_DEPTH
from ..rules.steps import Seen



@dataclass
class Radiance:
    """What a front-to-back walk carries from one segment to the next (Dr.Jit loop state).

    ``L``: the radiance so far (in an adjoint pass: the radiance still to come, peeled step by
    step); ``tau``: the optical depth so far (a Float where every extinction is grey);
    ``steps``: samples taken (counted with ``steps_aov``); ``δL``: the image tangent so far
    (forward-mode adjoint pass)."""
    L: mi.Spectrum
    tau: object
    steps: mi.UInt32
    δL: mi.Spectrum

    @staticmethod
    def start(ctx, L=None) -> "Radiance":
        """Nothing seen yet; ``L``: the primal radiance an adjoint pass peels."""
        return Radiance(mi.Spectrum(0.0 if L is None else L), mi.Float(0.0) if ctx.grey else mi.Spectrum(0.0),
                        mi.UInt32(0), mi.Spectrum(0.0))


@dataclass
class Skipper:
    """Empty-space skipping along one segment (Dr.Jit loop state): the segment's ray in its
    medium's macrocell grid and the ray parameter of the next macrocell lookup."""
    unit_ray: object
    t_check: mi.Float

    @staticmethod
    def start(ctx, seg) -> "Skipper":
        if not ctx.skipping:
            return Skipper(None, mi.Float(dr.inf))
        return Skipper(ctx.media.unit_rays(seg.idx, seg.ray), mi.Float(-dr.inf))


@dr.syntax
def skip(ctx, seg, step, skipper, active):
    """(lanes that evaluate the step, next step index, the skipper for the next step): with
    empty-space skipping, the macrocell is looked up when a step whose interval [lo, hi] (a
    sample: lo = hi) starts past the last lookup's exit. A step that lies inside an empty block
    is not evaluated and the march jumps to the first step that reaches past the block (a little
    before its exit, so nothing of a non-empty cell is lost); in a non-empty cell the steps up to
    the exit of the non-empty block around it need no lookup."""
    k = step.k
    if dr.hint(not ctx.skipping, mode="scalar"):
        return active, k + 1, skipper
    t_check = skipper.t_check
    sample = mi.Bool(active)
    k_next = k + 1
    if active & (step.lo >= t_check):                    # a branch: skipped inside a block
        empty, t_exit = ctx.media.empty_exit(seg.idx, skipper.unit_ray, step.lo, active)
        edge = t_exit - 1e-3 * ctx.dx
        empty &= step.hi <= edge
        k_jump = mi.UInt32(dr.clip(ctx.rule.index_past(seg, edge), 0.0, 4294967040.0))
        k_next = dr.select(empty, dr.maximum(k + 1, k_jump), k + 1)
        sample = active & ~empty
        t_check = dr.select(empty, t_check, t_exit)
    return sample, k_next, Skipper(skipper.unit_ray, t_check)


def step_range(ctx, seg):
    """(segment, first step, end step) that this render marches: all of it, or a brick's own:
    its own samples of the global step grid (:func:`dvr_mi.media.bricks.owned_steps`), or, for a rule
    exact on any partition of a segment, the segment clipped to the brick
    (:func:`dvr_mi.media.bricks.owned_segment`)."""
    if ctx.bricked and ctx.rule.partition_exact:
        seg = owned_segment(ctx.media, seg)
    n = ctx.rule.num_steps(seg, ctx.max_steps)
    if ctx.bricked and not ctx.rule.partition_exact:
        return (seg, *owned_steps(ctx.media, ctx.rule, seg, n))
    return seg, mi.UInt32(0), n


def seen_at(ctx, L, T, tau, inputs, pass_: Pass) -> Seen:
    """What the march has seen at a step (:class:`dvr_mi.rules.steps.Seen`): in the primal the
    radiance so far; in an adjoint pass, where ``L`` is the radiance still to come, the primal's
    radiance so far (the ray's primal value less L) and that rest; in both the transmittance T,
    the optical depth left before the march stops (``tau``: so far) and the shading."""
    left = ctx.tau_stop - least(tau)
    if pass_.primal:
        return Seen(L, T, inputs.pilot, depth_left=left, shade=ctx.shade)
    return Seen(inputs.primal - L, T, inputs.pilot, rest=L, adjoint=(pass_.mode, pass_.δL), depth_left=left,
                shade=ctx.shade)


def shading(ctx, seg, p, optics, active, inputs):
    """(emitted colour, sigma) of a step (its :class:`dvr_mi.rules.steps.StepOptics`): the shading
    mode's at p, or the colour itself where the rule shaded its own nodes."""
    if ctx.rule.node_shading:
        return optics.colour, optics.sigma
    return ctx.shade(seg, p, optics.sigma, optics.colour, active, inputs, optics.gradient)


@dr.syntax
def march_front_to_back(ctx, seg, inputs, acc: Radiance, active, pass_: Pass = PRIMAL) -> Radiance:
    """March the segment front to back: C += T alpha c, tau += sigma h, T = exp(-tau) (both sums
    compensated within the segment, :func:`dvr_mi.rules.compositing.over`).

    One body for both passes, as Mitsuba's ``prbvolpath``: in an adjoint pass (``pass_``: its
    mode, Forward / Backward, and ``δL``, the adjoint radiance; ``acc.L`` the primal radiance) the same
    samples are evaluated again attached to the parameters (``dr.resume_grad``), transparent
    ones too (a derivative can be non-zero where sigma is 0), ``L`` is peeled by each step's
    emission and the step's contribution (:func:`dvr_mi.rules.compositing.over_adjoint`) is
    backpropagated scaled by ``δL`` (Backward) or its tangent added to ``acc.δL`` (Forward).
    Constant memory per ray: nothing is taped. Early termination stops where the primal stopped
    (the same optical depth): the gradient of what was rendered."""
    primal, (mode, δL) = pass_.primal, pass_
    rule, media = ctx.rule, ctx.media
    L, tau, steps, δL_out = acc.L, acc.tau, acc.steps, acc.δL
    seg, k, n = step_range(ctx, seg)
    active = active & (k < n) & (least(tau) < ctx.tau_stop)
    skipper = Skipper.start(ctx, seg)
    T, tau_comp, L_comp = dr.exp(-tau), type(tau)(0.0), mi.Spectrum(0.0)
    carry = rule.start(media)
    while dr.hint(active, label="dvr: march (front to back)"):
        step = rule.step(seg, k)
        p = seg.at(step.t)
        sample, k_next, skipper = skip(ctx, seg, step, skipper, active)
        # primal: real branches, on the CPU too (a packet of rays in empty cells skips the work);
        # adjoint: no branch (Python True), masked lanes: forward-mode tangents formed inside a
        # symbolic branch came out 0 (Dr.Jit 1.5.0)
        evaluate = sample if primal else True
        if evaluate:
            with dr.resume_grad(when=not primal):
                seen = seen_at(ctx, L, T, tau, inputs, pass_)
                optics = rule.optics(media, seg, step, carry, sample, seen=seen)
                carry, tangent = optics.carry, optics.tangent
                # the primal shades only what is seen; the adjoint also what has a derivative
                shaded = sample & (dr.max(optics.sigma) > 0.0) if primal else sample
                evaluate = shaded if primal else True
                if evaluate:
                    Le, sigma = shading(ctx, seg, p, optics, shaded, inputs)
                    tau_k = (sigma[0] if ctx.grey else sigma) * step.h
                    if dr.hint(primal, mode="scalar"):
                        L, L_comp, tau, tau_comp, T = over(L, L_comp, T, tau, tau_comp, tau_k, Le)
                    else:
                        tau_k = dr.select(shaded, tau_k, 0.0)
                        L, L_comp, tau, tau_comp, T, Lo = over_adjoint(L, L_comp, T, tau, tau_comp, tau_k, Le)
                        δL_out = propagate(mode, δL, Lo, shaded, δL_out)
                        if dr.hint(tangent is not None, mode="scalar"):
                            δL_out += tangent               # a rule that propagated its own
            if dr.hint(primal and ctx.count_steps, mode="scalar"):
                steps += 1
        k = k_next
        active &= (k < n) & (least(tau) < ctx.tau_stop)
    return Radiance(compensated(L, L_comp), tau, steps, δL_out)


@dr.syntax
def march_back_to_front(ctx, seg, inputs, C, active):
    """March the segment from b to a: C = alpha c + (1 - alpha) C, from the radiance C behind it
    (compensated within the segment, :func:`dvr_mi.rules.compositing.under`); returns the radiance in
    front of it."""
    rule, media = ctx.rule, ctx.media
    k = rule.num_steps(seg, ctx.max_steps)
    active = active & (k > 0)
    comp = mi.Spectrum(0.0)
    carry = rule.start(media)
    seen = Seen(mi.Spectrum(0.0), mi.Float(1.0), inputs.pilot, shade=ctx.shade)
    while dr.hint(active, label="dvr: march (back to front)"):
        k -= 1
        step = rule.step(seg, k)
        p = seg.at(step.t)
        optics = rule.optics(media, seg, step, carry, active, forward=False, seen=seen)
        carry = optics.carry
        Le, sigma = shading(ctx, seg, p, optics, active, inputs)
        C, comp = under(C, comp, alpha_from_optical_depth(sigma * step.h), Le)
        active &= k > 0
    return compensated(C, comp)


@dr.syntax
def optical_depth(ctx, seg, tau, active):
    """tau + the optical depth of the segment (the context's quadrature rule), up to
    :data:`SHADOW_DEPTH`."""
    rule, media = ctx.rule, ctx.media
    n = rule.num_steps(seg, ctx.max_steps)
    k = mi.UInt32(0)
    active = active & (k < n)
    skipper = Skipper.start(ctx, seg)
    carry = rule.start(media)
    while dr.hint(active, label="dvr: shadow march"):
        step = rule.step(seg, k)
        sample, k_next, skipper = skip(ctx, seg, step, skipper, active)
        if sample:
            d_tau, carry = rule.depth(media, seg, step, carry, sample)
            tau += d_tau
        k = k_next
        active &= (k < n) & (dr.min(tau) < SHADOW_DEPTH)
    return tau
