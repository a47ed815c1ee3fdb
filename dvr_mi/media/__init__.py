"""The media a ``dvr`` render reads: the ``tfmedium`` plugin, the adapters that give Mitsuba's
own media and ``tfmedium`` one interface, grid normals for shading, and a medium's brick. May
import :mod:`dvr_mi.core`, :mod:`dvr_mi.classification`, :mod:`dvr_mi.volumes`,
:mod:`dvr_mi.space` and :mod:`dvr_mi.rules`."""
