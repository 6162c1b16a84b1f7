"""Studies on Dask: sweeps, Monte Carlo over road seeds, controller tuning (docs/sweeps.md).

``definition`` reads sweep files, ``point`` is the pure function of one point,
``engine`` runs points in-process or on Dask, ``study`` persists and tabulates
a sweep, ``tune`` searches controller parameters on the same engine.
"""
