"""Writing the 13 nuScenes JSON tables: deterministic tokens and streamed, atomic list files.

Large tables (sample, sample_data, ego_pose, sample_annotation, instance) are streamed scene by scene so
that memory stays bounded; each file is written under a temporary name and renamed when complete.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from genad_data.nuscenes.schema import TABLES


class JsonListWriter:
    """Streams records into a JSON list file atomically (``<name>.json.partial`` → ``<name>.json``)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.tmp, "w", encoding="utf-8")
        self._fh.write("[")
        self.count = 0

    def append(self, record: dict) -> None:
        self._fh.write(",\n" if self.count else "\n")
        self._fh.write(json.dumps(record, separators=(",", ":")))
        self.count += 1

    def extend(self, records) -> None:
        for r in records:
            self.append(r)

    def close(self) -> None:
        self._fh.write("\n]\n")
        self._fh.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self._fh.close()
        self.tmp.unlink(missing_ok=True)


class TableSet:
    """One writer per nuScenes table under ``<root>/<version>/``."""

    def __init__(self, root: Path, version: str):
        self.dir = Path(root) / version
        self.writers = {name: JsonListWriter(self.dir / f"{name}.json") for name in TABLES}

    def __getitem__(self, table: str) -> JsonListWriter:
        return self.writers[table]

    def close(self) -> None:
        for w in self.writers.values():
            w.close()

    def abort(self) -> None:
        for w in self.writers.values():
            w.abort()


def link_chain(records: list[dict]) -> None:
    """Set ``prev`` / ``next`` of consecutive records (in list order), "" at the ends."""
    for i, r in enumerate(records):
        r["prev"] = records[i - 1]["token"] if i > 0 else ""
        r["next"] = records[i + 1]["token"] if i + 1 < len(records) else ""
