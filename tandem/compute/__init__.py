"""Where Monte Carlo work runs (this process, local processes or a Dask cluster) and the numba cache warm-up."""
