"""Volumes as users have them: one reader per file format, each returning the volume in its
physical place, a volume's summary (``dvr-mi info``), the scene written around a volume file,
and the Marschner-Lobb test signal. May import :mod:`dvr_mi.core` and
:mod:`dvr_mi.classification`."""
