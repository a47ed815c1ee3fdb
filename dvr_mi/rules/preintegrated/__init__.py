"""The ``preintegrated`` rule: its steps and what it prepares of each medium (:mod:`.rule`),
and the tables and exact integrals of a step between two data samples (:mod:`.tables`)."""
