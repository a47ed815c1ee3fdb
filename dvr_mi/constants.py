"""Scalars that kernels read from memory instead of having them baked in.

``dr.opaque`` keeps a value out of the kernel's code, but Dr.Jit still merges opaque values that
happen to be equal (a scale of 1 and a majorant of 1 become one kernel parameter), so the kernel's
structure, and with it the compiled-kernel cache, depends on coincidences between values. Values
gathered from one evaluated array never merge: new values, equal or not, reuse the kernel.
"""
from __future__ import annotations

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
