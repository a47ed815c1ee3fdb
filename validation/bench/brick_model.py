"""A cost model of a bricked frame, fitted on measured frames (:mod:`dvr_mi.validation.bench.bricks`),
that predicts the frame time for more workers and machines.

Assumptions, stated where the numbers are: every worker process runs one Dr.Jit thread on a core
of its own, as fast as this machine's; a brick's render costs a fixed part and a part per pixel of
its rectangle (:func:`fit`: least squares over the measured bricks); a worker renders its bricks
one after the other and the workers in parallel, the bricks dealt as the renderer deals them
(swapped between workers by their times); the client composites per pixel of the pieces it
receives and of the frame; each task costs the client and the scheduler a fixed time (the rest
of the measured frame). Transfer over a network, stragglers and the scheduler's own limits at
many workers are not in it.

    brick(P)  = a + b P                    (s; P: the brick's traced pixels)
    frame(W)  = max over workers of the sum of their bricks' times (balanced)
                + c (sum of P + frame pixels) + t (bricks + 1)

Worked numbers: a = 0.01 s, b = 1e-6 s, two bricks of 1e5 pixels each on one worker: 0.22 s of
bricks; on two workers: 0.11 s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvr_mi.distributed.balance import balanced, worker_loads
from dvr_mi.render.camera import look_at, pixel_rectangle
from dvr_mi.space.geometry import box_corners


@dataclass(frozen=True)
class BrickCosts:
    """The fitted constants: ``a`` (s a brick), ``b`` (s a traced pixel), ``c`` (s a composited
    pixel), ``t`` (s a task of a frame)."""
    a: float
    b: float
    c: float
    t: float

    def frame(self, pixels, workers, frame_pixels):
        """Predicted seconds of a frame whose bricks trace ``pixels`` (one entry a brick), spread
        over ``workers`` as the renderer spreads them: dealt in turn, then swapped by their
        times (:func:`dvr_mi.distributed.balance.balanced`)."""
        costs = {k: self.a + self.b * p for k, p in enumerate(pixels)}
        homes, _ = balanced(costs, {k: k % workers for k in costs})
        load = max(worker_loads(costs, homes).values())
        return float(load + self.c * (sum(pixels) + frame_pixels) + self.t * (len(pixels) + 1))


def fit(bricks, frames, frame_pixels):
    """:class:`BrickCosts` from measured ``bricks`` ((pixels, seconds) of each brick's render) and
    ``frames`` (each: (seconds of the frame, the sum of its bricks' seconds per worker (a list),
    its composite's seconds, its traced pixels (sum), its brick count))."""
    P = np.array([p for p, _ in bricks], np.float64)
    S = np.array([s for _, s in bricks], np.float64)
    A = np.stack([np.ones_like(P), P], axis=1)
    (a, b), *_ = np.linalg.lstsq(A, S, rcond=None)
    c = float(np.mean([comp / (traced + frame_pixels) for _, _, comp, traced, _ in frames]))
    t = float(np.mean([max(0.0, (sec - max(per) - comp)) / (n + 1) for sec, per, comp, _, n in frames]))
    return BrickCosts(float(a), float(b), c, t)


def rectangles(bricks, box, camera, res):
    """Pixels of the rectangle each brick's world box projects to (clipped to the frame): what a
    brick of ``bricks`` (:func:`dvr_mi.media.bricks.layout`'s, voxel ranges of a grid filling the
    world ``box`` (lo, hi) with ``resolution``) traces, seen by a pinhole ``camera`` (origin,
    target, up, x field of view in degrees) on a square frame of ``res`` pixels."""
    origin, target, up, fov = camera
    m = look_at(origin, target, up)
    lo, hi = np.asarray(box[0], np.float64), np.asarray(box[1], np.float64)
    out = []
    for brick, resolution in bricks:
        n = np.asarray(resolution, np.float64)
        corners = box_corners(lo + (hi - lo) * np.asarray(brick.lo) / n, lo + (hi - lo) * np.asarray(brick.hi) / n)
        rect = pixel_rectangle(m, fov, (res, res), corners, margin=0)
        h, w = (res, res) if rect is None else rect[2:]
        out.append(w * h)
    return out
