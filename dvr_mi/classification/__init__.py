"""Classification, the user's transfer function: data value -> (colour, extinction), its
piecewise-linear knots as a kernel evaluates them, and the presets (ParaView JSON). May import
:mod:`dvr_mi.core`."""
