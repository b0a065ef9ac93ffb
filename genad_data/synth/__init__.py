"""Synthetic nuScenes-format worlds: a procedural town, traffic, an ego vehicle and its sensors."""
