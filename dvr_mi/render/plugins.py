"""Registration of the plugins (``dvr``, ``tfmedium``) for each Mitsuba variant.

Python plugin classes derive from the variant's own ``mi.Medium`` / ``RBIntegrator``, so the
plugin modules are (re-)imported once per variant. Scalar and polarized variants get stand-ins
whose constructor raises a clear error instead of Mitsuba's "Plugin not found".
"""
from __future__ import annotations

import importlib
import sys

import mitsuba as mi

#: Variants the plugins support (the cuda_ad_* twins are written for but untested here).
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "llvm_ad_mono", "llvm_ad_spectral",
                      "cuda_ad_rgb", "cuda_ad_mono", "cuda_ad_spectral")
PLUGIN_MODULES = ("dvr_mi.media.tfmedium", "dvr_mi.render.integrator")

_registered: set[str] = set()


def register(variant: str | None = None) -> None:
    """Register the plugins for ``variant`` (default: the current one); idempotent."""
    variant = variant or mi.variant()
    if variant is None or variant in _registered or variant != mi.variant():
        return
    if variant in SUPPORTED_VARIANTS:
        for name in PLUGIN_MODULES:
            if name in sys.modules:
                importlib.reload(sys.modules[name])
            else:
                importlib.import_module(name)
    else:
        for plugin, register_fn in (("dvr", mi.register_integrator), ("tfmedium", mi.register_medium)):
            register_fn(plugin, _unsupported(plugin, variant))
    _registered.add(variant)


def _unsupported(plugin, variant):
    def make(props):
        raise RuntimeError(
            f"{plugin}: the Mitsuba variant '{variant}' is not supported; dvr_mi needs a JIT "
            f"variant: {', '.join(SUPPORTED_VARIANTS)} (mi.set_variant('llvm_ad_rgb'))")
    return make


def on_variant_change(old, new):
    """Mitsuba's variant callback: register the plugins for the ``new`` variant."""
    if new is not None:
        register(new)
