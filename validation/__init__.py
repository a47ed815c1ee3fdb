"""The physics validator (``dvr-mi validate``): studies with verdicts (``studies/``), what they
share (records, metrics, scenes, the volpath comparison, timing, plots, the inverse problems), the
benchmarks (``bench/``) and the peer renderers they compare with (``peers/``)."""
