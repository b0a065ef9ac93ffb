"""Vector-map polylines cut to a rectangular patch with VAD's per-class rules.

The shards store each keyframe's map on a patch larger than any model or evaluation patch
(``genad_data.shards.schema.MAP_PATCH_*``). :func:`cut_map` cuts those polylines to a smaller axis-aligned
rectangle of the same 2-D frame (whatever frame the caller's points are in; metres), the way the shards were
vectorised (VAD / MapTR rules):

* dividers are clipped to the patch, every line part becomes an element;
* boundaries are clipped to the patch shrunk by ``ring_margin_m`` (0.2 m) and the parts of one polyline are
  line-merged, so a boundary cut by the patch ends 0.2 m inside it;
* pedestrian crossings are cut as *areas*: the crossing area (the rings' polygons, exteriors minus holes,
  whatever their orientation) is intersected with the patch and its rings are the elements, so a cut crossing
  stays a closed ring (first point repeated last) along the patch edge. An open crossing polyline (none in the
  shards) is clipped like a boundary but to the patch grown by the margin.

Elements entirely inside their clip box are kept unchanged, elements entirely outside (or of zero extent) are
dropped without geometry work; line parts of zero length are dropped. Used by the evaluator
(``genad_eval.map_ap.clip_gt_map``, the protocol's patch) and by the training targets (the model's BEV patch).
"""
from __future__ import annotations

import functools
from typing import Final, Sequence

import numpy as np
import shapely

from genad_data.classes import MAP_CLASSES

DIVIDER: Final[int] = MAP_CLASSES.index("divider")
PED_CROSSING: Final[int] = MAP_CLASSES.index("ped_crossing")
BOUNDARY: Final[int] = MAP_CLASSES.index("boundary")
#: Boundaries are cut this far inside the patch (m), as VAD's vectoriser.
RING_MARGIN_M: Final[float] = 0.2

Bounds = tuple[float, float, float, float]   # (x0, y0, x1, y1), m


def _to_lines(lines: list[np.ndarray]) -> np.ndarray:
    """An array of shapely LineStrings from polylines of any lengths."""
    return shapely.linestrings(np.concatenate(lines), indices=np.repeat(np.arange(len(lines)), [len(x) for x in lines]))


def _line_parts(geometries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The LineString parts of positive length of each geometry (multi-parts and collections flattened; points
    etc. left out) and the index of the geometry each part comes from (sorted, parts in order)."""
    parts, owner = shapely.get_parts(geometries, return_index=True)
    while True:
        kind = shapely.get_type_id(parts)
        nested = (kind == shapely.GeometryType.MULTILINESTRING) | (kind == shapely.GeometryType.GEOMETRYCOLLECTION)
        if not nested.any():
            break
        sub, index = shapely.get_parts(parts[nested], return_index=True)
        parts = np.concatenate([parts[~nested], sub])
        owner = np.concatenate([owner[~nested], owner[nested][index]])
        order = np.argsort(owner, kind="stable")
        parts, owner = parts[order], owner[order]
    keep = (shapely.get_type_id(parts) == shapely.GeometryType.LINESTRING) & (shapely.length(parts) > 0)
    return parts[keep], owner[keep]


def _clip_lines(lines: list[np.ndarray], bounds: Bounds, merge: bool) -> list[list[np.ndarray]]:
    """For each polyline (P_i, 2), its line parts (Q, 2) inside the rectangle ``bounds``, line-merged per
    polyline when ``merge`` (as the shards merge the parts of a ring)."""
    if not lines:
        return []
    parts, owner = _line_parts(shapely.intersection(_to_lines(lines), shapely.box(*bounds)))
    if merge:
        several = np.bincount(owner, minlength=len(lines))[owner] > 1
        if several.any():
            owners = np.unique(owner[several])
            merged = shapely.line_merge(shapely.multilinestrings(parts[several],
                                                                 indices=np.searchsorted(owners, owner[several])))
            merged_parts, merged_owner = _line_parts(merged)
            parts = np.concatenate([parts[~several], merged_parts])
            owner = np.concatenate([owner[~several], owners[merged_owner]])
            order = np.argsort(owner, kind="stable")
            parts, owner = parts[order], owner[order]
    out: list[list[np.ndarray]] = [[] for _ in lines]
    if len(parts):
        coords, index = shapely.get_coordinates(parts, return_index=True)
        splits = np.flatnonzero(np.diff(index)) + 1
        for o, c in zip(owner, np.split(coords, splits)):
            out[o].append(c)
    return out


def _clip_crossings(rings: list[np.ndarray], bounds: Bounds) -> list[np.ndarray]:
    """The closed rings (Q, 2) of the crossing area inside the rectangle. The area is the symmetric difference of
    the rings' polygons: exteriors minus holes (an island in a hole included), whatever their orientation."""
    rings = [r for r in rings if len(r) >= 4]
    if not rings:
        return []
    polygons = shapely.polygons(shapely.linearrings(np.concatenate(rings),
                                                    indices=np.repeat(np.arange(len(rings)), [len(r) for r in rings])))
    area = functools.reduce(shapely.symmetric_difference, shapely.make_valid(polygons))
    area = shapely.intersection(area, shapely.box(*bounds))
    out = []
    for polygon in shapely.get_parts(area):
        if polygon.geom_type != "Polygon" or polygon.is_empty:
            continue
        for ring in [polygon.exterior, *polygon.interiors]:
            if ring.length > 0:
                out.append(shapely.get_coordinates(ring))
    return out


def cut_map(classes: np.ndarray | Sequence[int], polylines: Sequence[np.ndarray], bounds: Bounds,
            ring_margin_m: float = RING_MARGIN_M) -> list[tuple[int, np.ndarray]]:
    """(class id, polyline (Q, 2)) of every map element cut to the patch ``bounds`` = (x0, y0, x1, y1) (module
    docstring): dividers first, then crossings, then boundaries, each class in input order.

    ``classes`` (M,) are ``MAP_CLASSES`` ids (others are dropped), ``polylines`` M arrays (P_i, 2) in the frame of
    ``bounds`` (m); polylines of fewer than 2 points are dropped.
    """
    classes = np.asarray(classes, dtype=np.int64).reshape(-1)
    if len(classes) != len(polylines):
        raise ValueError(f"cut_map: {len(classes)} classes for {len(polylines)} polylines")
    points = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polylines]
    keep = [i for i, p in enumerate(points) if len(p) >= 2]
    if not keep:
        return []
    classes = classes[keep]
    lines = [points[i] for i in keep]
    lengths = np.array([len(p) for p in lines])
    flat = np.concatenate(lines)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    lo, hi = np.minimum.reduceat(flat, starts, axis=0), np.maximum.reduceat(flat, starts, axis=0)

    x0, y0, x1, y1 = (float(v) for v in bounds)
    m = float(ring_margin_m)
    boxes = {DIVIDER: (x0, y0, x1, y1), PED_CROSSING: (x0, y0, x1, y1), BOUNDARY: (x0 + m, y0 + m, x1 - m, y1 - m)}
    table = np.array([boxes[c] for c in range(len(MAP_CLASSES))])
    known = (classes >= 0) & (classes < len(MAP_CLASSES))
    box = np.where(known[:, None], table[np.clip(classes, 0, len(MAP_CLASSES) - 1)], [np.inf, np.inf, -np.inf, -np.inf])
    box_lo, box_hi = box[:, :2], box[:, 2:]
    inside = np.all(lo >= box_lo, axis=1) & np.all(hi <= box_hi, axis=1)
    outside = np.any(hi < box_lo, axis=1) | np.any(lo > box_hi, axis=1) | np.all(lo == hi, axis=1)   # or length 0
    cut = ~inside & ~outside

    out: dict[int, list[np.ndarray]] = {DIVIDER: [], PED_CROSSING: [], BOUNDARY: []}
    for cls in (DIVIDER, BOUNDARY):
        to_cut = np.flatnonzero((classes == cls) & cut)
        pieces = dict(zip(to_cut, _clip_lines([lines[i] for i in to_cut], boxes[cls], merge=cls == BOUNDARY)))
        for i in np.flatnonzero((classes == cls) & ~outside):     # in the input order
            out[cls] += pieces[i] if cut[i] else [lines[i]]
    crossing = np.flatnonzero(classes == PED_CROSSING)
    if cut[crossing].any():
        closed = np.array([np.array_equal(lines[i][0], lines[i][-1]) for i in crossing])
        out[PED_CROSSING] = _clip_crossings([lines[i] for i in crossing[closed]], boxes[PED_CROSSING])
        # an open crossing polyline (none in the shards) is cut like the shards cut rings: patch grown by the margin
        open_lines = [lines[i] for i in crossing[~closed] if not outside[i]]
        out[PED_CROSSING] += [c for parts in _clip_lines(open_lines, (x0 - m, y0 - m, x1 + m, y1 + m), merge=True)
                              for c in parts]
    else:
        out[PED_CROSSING] = [lines[i] for i in crossing if inside[i]]
    return [(cls, line) for cls in (DIVIDER, PED_CROSSING, BOUNDARY) for line in out[cls]]
