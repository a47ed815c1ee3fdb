"""Scalars that kernels read from memory instead of having them baked in.

``dr.opaque`` keeps a value out of the kernel's code, but Dr.Jit still merges opaque values that
happen to be equal (a scale of 1 and a majorant of 1 become one kernel parameter), so the kernel's
structure, and with it the compiled-kernel cache, depends on coincidences between values. Values
gathered from one evaluated array never merge: new values, equal or not, reuse the kernel.
"""
from __future__ import annotations

import numpy as np
import drjit as dr
import mitsuba as mi

#: Luminance weights of linear sRGB (the ones ``mi.luminance`` uses): a colour in mono variants.
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])

#: Shadow rays stop marching beyond this optical depth (transmittance < 1e-7).
SHADOW_DEPTH = 16.0


class KernelConstants:
    """A few scalars (``mi.Float`` by default) in one device array; ``c[i]`` is entry i read
    inside a kernel. The entries are gathered once, here, so that a frozen frame
    (:mod:`dvr_mi.render.frozen`) finds each as an input: a gather issued while a frozen function is
    recorded stays in the kernel (in the loops too), where a traced one reads an evaluated
    scalar."""

    def __init__(self, values, dtype=None):
        self.dtype = dtype or mi.Float
        cast = int if self.dtype is mi.UInt32 else float
        self.array = dr.copy(self.dtype([cast(v) for v in values]))
        # in memory, not a literal: one value (a single iso value, one medium) would otherwise be
        # a literal in every kernel that reads it, and another value compiles them all again
        dr.make_opaque(self.array)
        self.items = [dr.gather(self.dtype, self.array, mi.UInt32(i)) for i in range(len(values))]

    def __getitem__(self, i):
        return self.items[i]

    def __len__(self):
        return dr.width(self.array)


def owned_floats(a):
    """A Dr.Jit-allocated ``mi.Float`` copy of a numpy array. An array that wraps numpy memory
    may be unaligned, which changes the kernel (an 'align 1' load) and so defeats the kernel
    cache from one call to the next (measured: two kernels alternating over a transfer-function
    sweep); the product with an opaque 1 is a new, aligned buffer."""
    return _owned(a, mi.Float, np.float32)


def owned_words(a):
    """:func:`owned_floats` for a numpy array of uint32 words (``mi.UInt32``; bit masks)."""
    return _owned(a, mi.UInt32, np.uint32)


def _owned(a, dtype, np_dtype):
    x = dtype(np.ascontiguousarray(a, dtype=np_dtype).ravel()) * dr.opaque(dtype, 1)
    dr.eval(x)        # alone: a kernel per input keeps its own few alignment variants cached
    return x


def owned_tensor(a):
    """:func:`owned_floats` as an ``mi.TensorXf`` of the array's shape (volumes, tables)."""
    a = np.asarray(a)
    return mi.TensorXf(owned_floats(a), shape=a.shape)
