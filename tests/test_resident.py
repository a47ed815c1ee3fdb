"""dvr_mi.distributed.resident: a brick's pixel rectangle and the visibility order of bricks, against worked
numbers and against the per-pixel sort by entry distance."""
import itertools

import numpy as np

from dvr_mi.distributed.resident import crop, visibility_order


def test_crop_keeps_the_pixels_a_brick_met():
    img = np.zeros((4, 4, 5), np.float32)
    img[..., 3], img[..., 4] = 1.0, np.inf
    img[1, 2, 3], img[2, 1, 4] = 0.5, 3.0                 # one pixel dimmed, one entered (T = 1)
    piece = crop(img, (0, 0, 0))
    assert piece.offset == (1, 1) and piece.pixels.shape == (2, 2, 5)
    img[1, 2, 3], img[2, 1, 4] = 1.0, np.inf
    assert crop(img, None).pixels is None


def test_visibility_order_worked_numbers():
    index = [(0, 0, 0), (1, 0, 0), (2, 0, 0)]
    assert visibility_order(index, [(1, 0, 0), (0, 0, 0), (-1, 0, 0)], (3, 1, 1)) == [1, 0, 2]
    assert visibility_order(index, [(1, 0, 0)] * 3, (3, 1, 1)) == [2, 1, 0]       # the camera beyond x
    assert visibility_order(index, [(1, 0, 0), None, (-1, 0, 0)], (3, 1, 1)) is None


def test_visibility_order_agrees_with_entry_distances_on_random_rays():
    """A 3 x 2 x 2 grid of unequal boxes and cameras inside, outside and on a face: along every
    ray, the bricks it enters come in the order's sequence."""
    rng = np.random.default_rng(3)
    edges = [np.array([0.0, 1.0, 2.5, 3.0]), np.array([0.0, 2.0, 3.0]), np.array([0.0, 0.5, 2.0])]
    index = list(itertools.product(range(3), range(2), range(2)))
    for cam in ([1.7, 2.2, 0.3], [-2.0, 5.0, 1.0], [2.5, 1.0, 3.0], [0.2, -1.0, -4.0]):
        cam = np.array(cam)
        sides = [tuple(-1 if cam[a] < edges[a][i[a]] else (1 if cam[a] > edges[a][i[a] + 1] else 0)
                       for a in range(3)) for i in index]
        rank = {b: r for r, b in enumerate(visibility_order(index, sides, (3, 2, 2)))}
        for _ in range(300):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            hits = []
            for b, i in enumerate(index):
                lo = np.array([edges[a][i[a]] for a in range(3)])
                hi = np.array([edges[a][i[a] + 1] for a in range(3)])
                with np.errstate(divide="ignore", invalid="ignore"):
                    t0, t1 = (lo - cam) / d, (hi - cam) / d
                near, far = np.nanmax(np.minimum(t0, t1)), np.nanmin(np.maximum(t0, t1))
                if far > max(near, 0.0) + 1e-9:
                    hits.append((max(near, 0.0), b))
            seen = [b for _, b in sorted(hits)]
            assert [rank[b] for b in seen] == sorted(rank[b] for b in seen), (cam, d)
