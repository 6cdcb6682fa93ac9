"""Parameter studies: a scenario over a grid of parameter values and seeds, on Dask."""
