"""Brick homes balanced by what each brick's render costs: swaps of two bricks between two
workers (each worker keeps its count of bricks, and so its memory), and moves of a brick that holds
no voxels (the background), until no swap lowers the most loaded worker's time by enough to be
worth the two bricks' reloads.

A frame of resident bricks takes as long as its most loaded worker: the bricks nearest the camera
cover more pixels and march more samples, and a deal that ignores the camera (the checkerboard of
:func:`dvr_mi.distributed.bricked.checkerboard`) can leave one worker a third more than the other.
"""
from __future__ import annotations


def worker_loads(costs, homes):
    """{worker: the sum of its bricks' ``costs``} ({brick: seconds}; ``homes``: {brick: worker}).

    >>> worker_loads({0: 0.1, 1: 0.2, 2: 0.3}, {0: "a", 1: "b", 2: "a"})
    {'a': 0.4, 'b': 0.2}
    """
    out = {}
    for k, w in homes.items():
        out[w] = out.get(w, 0.0) + costs.get(k, 0.0)
    return out


def best_move(costs, homes, movable=(), least=0.0):
    """The swap (brick of the most loaded worker, brick of another, None) or move (brick in
    ``movable``, another worker) that lowers the larger of the two workers' loads the most, as
    ``(brick, to_worker, other_brick or None)``; None where none lowers the most loaded worker's
    load by more than ``least`` seconds.

    Worked numbers: worker a holds bricks 0 (0.10 s) and 3 (0.20 s), worker b bricks 1 (0.25 s),
    5 (0.05 s) and 7 (0.40 s): loads 0.30 and 0.70. Swapping 7 and 3 gives 0.50 and 0.50 (the
    larger 0.20 s lower), 1 and 0 0.55 and 0.45, 7 and 0 0.60 and 0.40:

    >>> best_move({0: 0.1, 3: 0.2, 1: 0.25, 5: 0.05, 7: 0.4}, {0: "a", 3: "a", 1: "b", 5: "b", 7: "b"})
    (7, 'a', 3)
    """
    loads = worker_loads(costs, homes)
    if len(loads) < 2:
        return None
    worst = max(loads, key=lambda w: (loads[w], w))
    best, best_peak = None, loads[worst] - least
    for i in (k for k, w in homes.items() if w == worst):
        ci = costs.get(i, 0.0)
        for other in (w for w in loads if w != worst):
            choices = [(j, costs.get(j, 0.0)) for j, w in homes.items() if w == other]
            if i in movable:
                choices.append((None, 0.0))
            for j, cj in choices:
                peak = max(loads[worst] - ci + cj, loads[other] + ci - cj)
                if peak < best_peak - 1e-12:
                    best, best_peak = (i, other, j), peak
    return best


def balanced(costs, homes, movable=(), gain=0.1, least=0.01):
    """``homes`` after the moves of :func:`best_move` until none gains, and those moves
    [(brick, from worker, to worker)]: each move lowers the most loaded worker's load by at
    least ``gain`` of it and ``least`` seconds (what a brick's reload and the noise of measured
    times are not worth).

    >>> balanced({0: 0.1, 3: 0.2, 1: 0.25, 5: 0.05, 7: 0.4}, {0: "a", 3: "a", 1: "b", 5: "b", 7: "b"})[1]
    [(7, 'b', 'a'), (3, 'a', 'b')]
    """
    homes, moves = dict(homes), []
    for _ in range(4 * len(homes)):                 # each move lowers the largest load: a bound, not a limit
        peak = max(worker_loads(costs, homes).values(), default=0.0)
        move = best_move(costs, homes, movable, max(least, gain * peak))
        if move is None:
            break
        i, to, j = move
        moves.append((i, homes[i], to))
        if j is not None:
            moves.append((j, to, homes[i]))
            homes[j] = homes[i]
        homes[i] = to
    return homes, moves
