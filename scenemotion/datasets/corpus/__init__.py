"""The training corpus: people moving in the procedural rooms (procedural + CMU mocap), stored as parquet."""
