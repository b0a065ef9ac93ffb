"""The 13 nuScenes JSON tables of a dataset, loaded once and indexed by token.

Frames as stored by nuScenes: ``ego_pose`` is ego → global, ``calibrated_sensor`` sensor → ego; quaternions
[w, x, y, z]; translations in metres; timestamps in microseconds.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from genad_data.nuscenes.schema import FOREIGN_KEYS, TABLES


class DatasetError(ValueError):
    """Bad nuScenes-format input; the message names the file, the record and the field."""


@dataclass
class NuScenesTables:
    """All tables of ``<dataroot>/<version>/`` with token indexes and the reverse links the devkit adds."""

    dataroot: Path
    version: str
    records: dict[str, list[dict]] = field(default_factory=dict)
    by_token: dict[str, dict[str, dict]] = field(default_factory=dict)

    @classmethod
    def load(cls, dataroot: Path | str, version: str, check_references: bool = True) -> "NuScenesTables":
        """Load and index the tables; with ``check_references`` a dangling token raises (see ``dangling``)."""
        root = Path(dataroot)
        if not (root / version).is_dir():
            raise DatasetError(f"{root / version}: no such version folder (is --version right?)")
        out = cls(root, version)
        for name in TABLES:
            path = root / version / f"{name}.json"
            if not path.exists():
                raise DatasetError(f"{path}: table {name!r} is missing")
            try:
                records = json.loads(path.read_text())
            except json.JSONDecodeError as exc:
                raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
            if not isinstance(records, list):
                raise DatasetError(f"{path}: expected a JSON list of records")
            index = {}
            for i, rec in enumerate(records):
                if "token" not in rec:
                    raise DatasetError(f"{path}: record {i} has no field 'token'")
                index[rec["token"]] = rec
            out.records[name] = records
            out.by_token[name] = index
        out._link()
        if check_references:
            problems = out.dangling()
            if problems:
                raise DatasetError(problems[0] + (f" (and {len(problems) - 1} more dangling references)"
                                                  if len(problems) > 1 else ""))
        return out

    def path_of(self, table: str) -> Path:
        return self.dataroot / self.version / f"{table}.json"

    def dangling(self) -> list[str]:
        """Every reference to a missing record, as messages naming the file, the record and the field."""
        problems = []
        for (table, fld), target in FOREIGN_KEYS.items():
            index = self.by_token[target]
            for rec in self.records[table]:
                value = rec.get(fld, "")
                values = value if isinstance(value, list) else [value]
                for v in values:
                    if v == "" and fld in ("prev", "next"):
                        continue
                    if v not in index:
                        problems.append(f"{self.path_of(table)}: record {rec['token']} field {fld!r} refers to "
                                        f"missing {target} {v!r}")
        return problems

    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with ``token``; a DatasetError names a dangling token."""
        try:
            return self.by_token[table][token]
        except KeyError:
            raise DatasetError(f"{self.dataroot / self.version / (table + '.json')}: no record with token {token!r}") from None

    def _link(self) -> None:
        self.sample_data_by_channel: dict[str, dict[str, str]] = {}   # sample token → channel → keyframe sd token
        self.annotations_of: dict[str, list[str]] = {}
        sensors = self.by_token["sensor"]
        calibs = self.by_token["calibrated_sensor"]
        self.channel_of: dict[str, str] = {}
        for sd in self.records["sample_data"]:
            calib = calibs.get(sd.get("calibrated_sensor_token", ""))
            sensor = sensors.get(calib["sensor_token"]) if calib else None
            if sensor is None:
                continue  # a dangling reference: reported by dangling()
            channel = sensor["channel"]
            self.channel_of[sd["token"]] = channel
            if sd.get("is_key_frame"):
                self.sample_data_by_channel.setdefault(sd["sample_token"], {})[channel] = sd["token"]
        for ann in self.records["sample_annotation"]:
            self.annotations_of.setdefault(ann["sample_token"], []).append(ann["token"])

    def category_of(self, annotation: dict) -> str:
        instance = self.get("instance", annotation["instance_token"])
        return self.get("category", instance["category_token"])["name"]

    def location_of_sample(self, sample: dict) -> str:
        scene = self.get("scene", sample["scene_token"])
        return self.get("log", scene["log_token"])["location"]
