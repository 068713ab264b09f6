"""Studies: parameter sweeps (local processes or Dask) to Parquet, and combination plots."""
