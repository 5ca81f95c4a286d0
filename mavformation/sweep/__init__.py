"""Many scenarios flown offline and tabulated, on one core or a Dask cluster (docs/sweeps.md)."""
