"""dvr-mi: classical direct volume rendering as Mitsuba 3 plugins (``dvr``, ``tfmedium``).

``import dvr_mi`` first makes sure Dr.Jit loads a safe libLLVM (see :mod:`dvr_mi._llvm`), then
registers the plugins for the current Mitsuba variant and again after every ``mi.set_variant``.
"""
from . import _llvm

_llvm.configure()

import drjit as dr  # noqa: E402  (must come after the LLVM check)
import mitsuba as mi  # noqa: E402

_llvm.check_loaded()

from .render.plugins import SUPPORTED_VARIANTS, on_variant_change, register  # noqa: E402

__version__ = "0.1.0"
__all__ = ["register", "SUPPORTED_VARIANTS", "__version__"]

mi.detail.add_variant_callback(on_variant_change)
register()
