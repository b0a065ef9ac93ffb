"""genad_data: read nuScenes-format logs, write Parquet shards, and synthesise nuScenes-format worlds."""
