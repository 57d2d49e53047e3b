"""The reports over runs of either dimension: convergence (work precision), stability, sweeps and the
methods they compare."""
