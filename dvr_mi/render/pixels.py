"""Which pixel each lane of a frame's wavefront renders: bands of tiles, so that the rays of one
SIMD packet stay coherent."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


#: Rows of a band of pixels visited column by column: lanes 0-15 of the wavefront cover a 4 x 4
#: tile (one AVX-512 packet), lanes 0-31 an 8 x 4 tile (one CUDA warp).
TILE_ROWS = 4


def tiled_pixels(idx, width: int, height: int, rows: int = TILE_ROWS):
    """Pixel (x, y) of wavefront lane ``idx`` (0 <= idx < width * height), visiting the image in
    bands of ``rows`` rows, each band column by column: neighbouring lanes get neighbouring
    pixels in both directions, so the rays of one SIMD packet stay coherent (row-major order
    spreads a packet over 16 pixels of one row). A bijection for any width and height (the last
    band may be shorter).

    Worked numbers: width 3, height 5, rows 4: lanes 0-3 are (0, 0)..(0, 3), lane 4 is (1, 0),
    lane 12 is (0, 4) (the last band has one row) and lane 14 is (2, 4)."""
    idx = mi.UInt32(idx)
    band = idx // (rows * width)
    y0 = band * rows
    r = idx - y0 * width
    # rows in this band (at least 1: a SIMD packet's lanes past the end compute too, and an
    # integer division by 0 there stops the process with SIGFPE)
    hb = dr.maximum(dr.minimum(height - y0, rows), 1)
    x = r // hb
    return mi.Vector2u(x, y0 + r - x * hb)


def frame_lane(x, y, width: int, height: int, rows: int = TILE_ROWS):
    """The wavefront lane of pixel (x, y): the inverse of :func:`tiled_pixels` (a part of a
    frame traced alone finds there the whole frame's lane of each of its pixels, and so the
    sampler's numbers a whole render draws for it).

    Worked numbers: width 3, height 5, rows 4: pixel (0, 4) is lane 12 and (2, 4) lane 14."""
    x, y = mi.UInt32(x), mi.UInt32(y)
    y0 = (y // rows) * rows
    hb = dr.minimum(height - y0, rows)
    return y0 * width + x * hb + (y - y0)
