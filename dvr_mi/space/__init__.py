"""Where things are along a ray: ray/box intersection, a grid's placement in the world, the
trilinear cells a ray crosses and the macrocells that empty-space skipping jumps over. May
import :mod:`dvr_mi.core` and :mod:`dvr_mi.classification`."""
