"""The benchmarks (make bench): each a script that prints its table and writes JSON; speed claims live here, never in tests."""
