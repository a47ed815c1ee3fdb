"""Peer renderers the benchmarks compare with (VTK)."""
