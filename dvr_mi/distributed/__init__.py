"""Beyond one process, on Dask: the cluster and its tasks, the sort-last composite, bricks
resident on workers and the bricked renderer. May import the packages of one process
(:mod:`dvr_mi.core` to :mod:`dvr_mi.render`); Dask only inside its functions."""
