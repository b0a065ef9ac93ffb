"""The nuScenes on-disk schema: table names and the fields of every record (as the release stores them)."""
from __future__ import annotations

from typing import Final

#: Field names of every table (the devkit adds further fields at load time; they are not stored).
TABLE_FIELDS: Final[dict[str, tuple[str, ...]]] = {
    "attribute": ("token", "name", "description"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "category": ("token", "name", "description"),
    "ego_pose": ("token", "timestamp", "rotation", "translation"),
    "instance": ("token", "category_token", "nbr_annotations", "first_annotation_token", "last_annotation_token"),
    "log": ("token", "logfile", "vehicle", "date_captured", "location"),
    "map": ("token", "log_tokens", "category", "filename"),
    "sample": ("token", "timestamp", "prev", "next", "scene_token"),
    "sample_annotation": ("token", "sample_token", "instance_token", "visibility_token", "attribute_tokens",
                          "translation", "size", "rotation", "prev", "next", "num_lidar_pts", "num_radar_pts"),
    "sample_data": ("token", "sample_token", "ego_pose_token", "calibrated_sensor_token", "timestamp",
                    "fileformat", "is_key_frame", "height", "width", "filename", "prev", "next"),
    "scene": ("token", "log_token", "nbr_samples", "first_sample_token", "last_sample_token", "name", "description"),
    "sensor": ("token", "channel", "modality"),
    "visibility": ("token", "level", "description"),
}

#: The 13 tables of a nuScenes version folder.
TABLES: Final[tuple[str, ...]] = tuple(sorted(TABLE_FIELDS))
