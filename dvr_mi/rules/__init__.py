"""The rules of the emission-absorption integral: how samples composite (front to back, back
to front, primal beside adjoint) and the quadrature rules (riemann, preintegrated, adaptive,
split with its cells and pieces). May import :mod:`dvr_mi.core`,
:mod:`dvr_mi.classification` and :mod:`dvr_mi.space`."""
