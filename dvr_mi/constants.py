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


class KernelConstants:
    """A few scalars (``mi.Float`` by default) in one device array; ``c[i]`` reads entry i
    inside a kernel."""

    def __init__(self, values, dtype=None):
        self.dtype = dtype or mi.Float
        cast = int if self.dtype is mi.UInt32 else float
        self.array = dr.copy(self.dtype([cast(v) for v in values]))
        dr.eval(self.array)

    def __getitem__(self, i):
        return dr.gather(self.dtype, self.array, mi.UInt32(i))

    def __len__(self):
        return dr.width(self.array)


def owned_floats(a):
    """A Dr.Jit-allocated ``mi.Float`` copy of a numpy array. An array that wraps numpy memory
    may be unaligned, which changes the kernel (an 'align 1' load) and so defeats the kernel
    cache from one call to the next (measured: two kernels alternating over a transfer-function
    sweep); the product with an opaque 1 is a new, aligned buffer."""
    x = mi.Float(np.ascontiguousarray(a, dtype=np.float32).ravel()) * dr.opaque(mi.Float, 1.0)
    dr.eval(x)        # alone: a kernel per input keeps its own few alignment variants cached
    return x


def owned_tensor(a):
    """:func:`owned_floats` as an ``mi.TensorXf`` of the array's shape (volumes, tables)."""
    a = np.asarray(a)
    return mi.TensorXf(owned_floats(a), shape=a.shape)
