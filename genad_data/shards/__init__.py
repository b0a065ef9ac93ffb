"""The Parquet shards: one row per keyframe; the only interface between genad_data and everyone else."""
