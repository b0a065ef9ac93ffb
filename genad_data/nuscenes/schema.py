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

#: (table, field) → the table the field refers to. ``prev``/``next`` may be "" at the ends of a chain;
#: list-valued fields (``attribute_tokens``, ``log_tokens``) refer with every element.
FOREIGN_KEYS: Final[dict[tuple[str, str], str]] = {
    ("calibrated_sensor", "sensor_token"): "sensor",
    ("instance", "category_token"): "category",
    ("instance", "first_annotation_token"): "sample_annotation",
    ("instance", "last_annotation_token"): "sample_annotation",
    ("map", "log_tokens"): "log",
    ("sample", "scene_token"): "scene",
    ("sample", "prev"): "sample",
    ("sample", "next"): "sample",
    ("sample_annotation", "sample_token"): "sample",
    ("sample_annotation", "instance_token"): "instance",
    ("sample_annotation", "attribute_tokens"): "attribute",
    ("sample_annotation", "visibility_token"): "visibility",
    ("sample_annotation", "prev"): "sample_annotation",
    ("sample_annotation", "next"): "sample_annotation",
    ("sample_data", "sample_token"): "sample",
    ("sample_data", "ego_pose_token"): "ego_pose",
    ("sample_data", "calibrated_sensor_token"): "calibrated_sensor",
    ("sample_data", "prev"): "sample_data",
    ("sample_data", "next"): "sample_data",
    ("scene", "log_token"): "log",
    ("scene", "first_sample_token"): "sample",
    ("scene", "last_sample_token"): "sample",
}
