"""``genad-data convert``: nuScenes-format logs → sharded Parquet (one row per keyframe)."""
