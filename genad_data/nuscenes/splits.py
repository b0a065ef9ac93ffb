"""Which split a scene belongs to: a dataset's own ``splits.json`` (synthetic sets), else nuScenes' official
scene lists for the version (trainval → train/val, mini → mini_train/mini_val, test → test)."""
from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from pathlib import Path

from genad_data.nuscenes.tables import DatasetError

SPLITS = ("train", "val", "test")


@lru_cache(maxsize=1)
def official_splits() -> dict[str, list[str]]:
    """nuScenes' official scene-name lists (train, val, test, mini_train, mini_val)."""
    return json.loads(resources.files("genad_data").joinpath("nuscenes_splits.json").read_text())


def scene_splits(dataroot: Path | str, version: str) -> dict[str, str]:
    """scene name → 'train' | 'val' | 'test' for a dataset."""
    path = Path(dataroot) / "splits.json"
    if path.exists():
        try:
            lists = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
        unknown = set(lists) - set(SPLITS)
        if unknown:
            raise DatasetError(f"{path}: unknown split names {sorted(unknown)} (expected {', '.join(SPLITS)})")
    else:
        official = official_splits()
        if version.endswith("mini"):
            lists = {"train": official["mini_train"], "val": official["mini_val"]}
        elif version.endswith("test"):
            lists = {"test": official["test"]}
        else:
            lists = {"train": official["train"], "val": official["val"]}
    return {name: split for split, names in lists.items() for name in names}
