"""The ``dvr`` integrator and what a frame is made of: the render context, the walks along a
ray, the marches, shading and lights, the pixels of the wavefront, frozen frames, camera moves,
and the plugins' registration. May import every package above it: :mod:`dvr_mi.core`,
:mod:`dvr_mi.classification`, :mod:`dvr_mi.volumes`, :mod:`dvr_mi.space`,
:mod:`dvr_mi.rules` and :mod:`dvr_mi.media`."""
