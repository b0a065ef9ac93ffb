"""The error of bad nuScenes-format input."""
from __future__ import annotations


class DatasetError(ValueError):
    """Bad nuScenes-format input; the message names the file, the record and the field."""
