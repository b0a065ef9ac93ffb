"""Reading a nuScenes map-expansion JSON (``maps/expansion/<location>.json``) into shapely geometry.

Coordinates are in the global (map) frame, metres. Indexes are built once at load.
"""
from __future__ import annotations

import json
from pathlib import Path

import shapely

from genad_data.nuscenes.tables import DatasetError


class MapExpansion:
    """One location's vector map: layers of records, nodes, lines and polygons by token."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: map expansion file is missing")
        try:
            data = json.loads(self.path.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{self.path}: not valid JSON ({exc})") from exc
        self.data = data
        self.version = str(data.get("version", ""))
        self._nodes = {n["token"]: (n["x"], n["y"]) for n in data.get("node", [])}
        self._lines = {l["token"]: l for l in data.get("line", [])}
        self._polygons = {p["token"]: p for p in data.get("polygon", [])}

    def layer(self, name: str) -> list[dict]:
        """Records of a layer (e.g. 'lane', 'ped_crossing'); a DatasetError if the layer is absent."""
        if name not in self.data:
            raise DatasetError(f"{self.path}: layer {name!r} is missing")
        return self.data[name]

    def _coords(self, node_tokens: list[str], where: str) -> list[tuple[float, float]]:
        try:
            return [self._nodes[t] for t in node_tokens]
        except KeyError as exc:
            raise DatasetError(f"{self.path}: {where} refers to missing node {exc.args[0]!r}") from None

    def polygon(self, token: str) -> shapely.Polygon:
        """The polygon (with holes) of a polygon token; holes without nodes are left out (as the devkit)."""
        rec = self._polygons.get(token)
        if rec is None:
            raise DatasetError(f"{self.path}: no polygon with token {token!r}")
        shell = self._coords(rec["exterior_node_tokens"], f"polygon {token}")
        holes = [self._coords(h["node_tokens"], f"polygon {token} hole") for h in rec.get("holes", [])
                 if h.get("node_tokens")]
        return shapely.Polygon(shell, holes)

    def line(self, token: str) -> shapely.LineString:
        """The line string of a line token."""
        rec = self._lines.get(token)
        if rec is None:
            raise DatasetError(f"{self.path}: no line with token {token!r}")
        return shapely.LineString(self._coords(rec["node_tokens"], f"line {token}"))

    def layer_geometries(self, name: str) -> list[shapely.Geometry]:
        """Geometry of every record of a polygon layer (``polygon_token``) or line layer (``line_token``)."""
        out = []
        for rec in self.layer(name):
            if "polygon_token" in rec:
                out.append(self.polygon(rec["polygon_token"]))
            elif "line_token" in rec:
                out.append(self.line(rec["line_token"]))
            elif "polygon_tokens" in rec:
                out.extend(self.polygon(t) for t in rec["polygon_tokens"])
        return out
