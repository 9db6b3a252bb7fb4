"""Storage: atomic writes, parquet tensors, and the content-addressed scene cache."""
