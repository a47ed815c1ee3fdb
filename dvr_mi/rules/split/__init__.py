"""The ``split`` rule: the rule (:mod:`.rule`), the cells and pieces of a ray and their
integrals (:mod:`.pieces`), and what it reads of a medium, walked cell by cell (:mod:`.volume`)."""
