"""Box columns of a keyframe: every annotation of the sample in the keyframe's ego frame.

Frames: annotations are stored box → global (``translation`` = geometric centre, ``rotation`` [w, x, y, z]);
``ego2global`` is the ego pose of the sample's LIDAR_TOP keyframe (``genad_data.convert.ego.keyframe_ego2global``).
Centres use the full 3-D inverse pose; the yaw is that of the box's x (length) axis in the ego frame,
counter-clockwise from ego +x (the devkit's ``quaternion_yaw`` of the ego-frame orientation). Sizes are
(w, l, h) as stored. Metres, radians, m/s.
"""
from __future__ import annotations

from collections.abc import Sequence
from itertools import repeat

import numpy as np

from genad_data.classes import CATEGORY_TO_DETECTION, DETECTION_CLASSES
from genad_data.frames import quaternions_to_matrices
from genad_data.nuscenes.annotations import AnnotationTable
from genad_data.nuscenes.tables import NuScenesTables
from genad_data.shards.schema import NUM_FUTURE

#: The devkit's ``box_velocity`` default: the largest gap (s) between the two annotations of a one-sided
#: difference; a centred difference may span twice as much.
MAX_TIME_DIFF_S = 1.5

_LABEL_OF: dict[str, int] = {name: i for i, name in enumerate(DETECTION_CLASSES)}


def box_columns(tables: NuScenesTables, sample: dict, ego2global: np.ndarray) -> dict:
    """The ``box_*`` columns of ``sample``: one entry per annotation, in file order (see ``SceneBoxes``;
    a converter that walks a whole scene builds one ``SceneBoxes`` for it instead)."""
    scene = SceneBoxes(tables, [sample], future_samples=_future_samples(tables, sample))
    return scene.columns(0, ego2global)


class SceneBoxes:
    """The box columns of a scene's samples: what does not depend on the keyframe's pose (future rows,
    velocities, rotations, labels, problems) is gathered once for the whole scene.

    ``box_velocity_mps``: the devkit's ``box_velocity`` (see ``annotation_velocities``) with z dropped and rotated
    (rotation only) into the ego frame, as VAD does; NaN where the devkit gives NaN.
    ``box_future_poses`` / ``box_future_mask``: the instance's annotations at the next 6 samples of the scene
    (followed through ``next``), each as (x, y, yaw) in the *current* ego frame; a step is placed by its
    sample (step s = the s-th next sample), so a step with no annotation — after the track ends, or in a gap
    of the track — has mask False and zeros. Without gaps this is VAD's "follow next up to 6 times". The chain
    is followed while each annotation lies on a later one of the next 6 samples.
    ``box_future_z_m``: the heights of the same future centres (current ego frame), 0 where the mask is False.

    A sample whose boxes read a bad annotation (its own, their ``prev``/``next`` neighbours or their future
    annotations) raises that annotation's problem (``AnnotationTable.problems``).
    """

    def __init__(self, tables: NuScenesTables, samples: Sequence[dict], future_samples: Sequence[dict] = ()):
        """``samples``: the scene's samples in time order (``future_samples``: the samples after the last one,
        when ``samples`` is not the whole scene)."""
        self.tables, self.samples = tables, list(samples)
        ann = self.ann = tables.annotations
        timeline = [tables.sample_row[s["token"]] for s in (*self.samples, *future_samples)]
        per_sample = [ann.rows_of_sample(r) for r in timeline[:len(self.samples)]]
        counts = [len(r) for r in per_sample]
        self.bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows = self.rows = np.concatenate(per_sample) if per_sample else np.zeros(0, dtype=np.int64)
        owner = np.repeat(np.arange(len(self.samples)), counts)
        self.futures = _future_rows(ann, rows, owner, timeline)
        self.valid = self.futures >= 0
        valid_rows = self.futures[self.valid]
        n = len(self.samples)
        per_sample_futures = np.bincount(owner, weights=self.valid.sum(axis=1), minlength=n).astype(np.int64)
        self.future_bounds = np.concatenate([[0], np.cumsum(per_sample_futures)]).astype(np.int64)
        self.future_centers = ann.translation_m[valid_rows]
        self.future_rotations = quaternions_to_matrices(ann.rotation_wxyz[valid_rows]) if len(valid_rows) else \
            np.zeros((0, 3, 3))
        self.centers = ann.translation_m[rows]
        self.rotations = quaternions_to_matrices(ann.rotation_wxyz[rows]) if len(rows) else np.zeros((0, 3, 3))
        self.velocities = annotation_velocities(ann, rows, tables.sample_timestamps_us)
        self.velocities[:, 2] = 0.0
        flags = ann.has_problem
        read_bad = flags[rows] | _flag(flags, ann.prev[rows]) | _flag(flags, ann.next[rows])
        read_bad |= (self.valid & flags[np.maximum(self.futures, 0)]).any(axis=1)
        self.bad = np.bincount(owner, weights=read_bad, minlength=n) > 0
        names = tables.instance_category
        self.categories = [names[i] for i in ann.instance[rows].tolist()]
        attribute_names = [r["name"] for r in tables.records["attribute"]]
        self.attributes = [attribute_names[a] if a >= 0 else "" for a in ann.attribute[rows].tolist()]
        self.visibility = ann.visibility[rows].tolist()
        self.size_array = ann.size_wlh_m[rows]
        self.lidar_pts = ann.num_lidar_pts[rows].tolist()
        self.radar_pts = ann.num_radar_pts[rows].tolist()
        self.instances = [ann.instance_token[i] for i in rows.tolist()]

    def columns(self, k: int, ego2global: np.ndarray, as_arrays: bool = False,
                global2ego: np.ndarray | None = None) -> dict:
        """The ``box_*`` columns of the k-th sample, whose keyframe ego pose is ``ego2global`` (4x4 ego → global).
        ``as_arrays``: the float and mask columns as numpy arrays (N, ...) (the same values; what
        ``genad_data.convert.shard_table`` builds a column from without Python floats). ``global2ego``:
        ``np.linalg.inv(ego2global)`` if already known (``ScenePoses.global2ego``)."""
        self.tables.check_sample(self.samples[k])  # a bad annotation of the sample (lenient load): skipped
        a, b = int(self.bounds[k]), int(self.bounds[k + 1])
        rows = self.rows[a:b]
        if self.bad[k]:
            self.ann.raise_first_problem(_read_rows(self.ann, rows, self.futures[a:b]))
        categories = self.categories[a:b]
        for i, name in enumerate(categories):
            if name is None:     # a category that is missing: the record lookup names it
                self.tables.category_of(self.ann[int(rows[i])])
        if global2ego is None:
            global2ego = np.linalg.inv(np.asarray(ego2global, dtype=np.float64))
        current = _poses_in(self.centers[a:b], self.rotations[a:b], global2ego)
        valid = self.valid[a:b]
        fa, fb = int(self.future_bounds[k]), int(self.future_bounds[k + 1])
        future_poses = np.zeros((b - a, NUM_FUTURE, 4))
        future_poses[valid] = _poses_in(self.future_centers[fa:fb], self.future_rotations[fa:fb], global2ego)
        velocities_ego = (self.velocities[a:b] @ global2ego[:3, :3].T)[:, :2]
        columns = {
            "box_category": categories,
            "box_label": [_LABEL_OF.get(CATEGORY_TO_DETECTION.get(c, ""), -1) for c in categories],
            "box_attribute": self.attributes[a:b],
            "box_visibility": self.visibility[a:b],
            "box_center_m": current[:, :3],
            "box_size_wlh_m": self.size_array[a:b],
            "box_yaw_rad": current[:, 3],
            "box_velocity_mps": velocities_ego,
            "box_num_lidar_pts": self.lidar_pts[a:b],
            "box_num_radar_pts": self.radar_pts[a:b],
            "box_instance_token": self.instances[a:b],
            "box_future_poses": future_poses[:, :, [0, 1, 3]].reshape(b - a, 3 * NUM_FUTURE),
            "box_future_mask": valid,
            "box_future_z_m": future_poses[:, :, 2],
        }
        if not as_arrays:
            columns = {name: v.tolist() if isinstance(v, np.ndarray) else v for name, v in columns.items()}
        return columns


def _flag(flags: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``flags[rows]`` with False where a row is NONE / BROKEN (negative)."""
    return np.where(rows >= 0, flags[np.maximum(rows, 0)], False)


def _read_rows(ann: AnnotationTable, rows: np.ndarray, futures: np.ndarray) -> np.ndarray:
    """The annotation rows a sample's boxes read: its own, their neighbours (velocity) and their futures."""
    read = np.concatenate([rows, ann.prev[rows], ann.next[rows], futures.ravel()])
    return read[read >= 0]


def _poses_in(centers: np.ndarray, rotations: np.ndarray, global2ego: np.ndarray) -> np.ndarray:
    """(N, 4) x, y, z, yaw of boxes (global centres (N, 3), box → global rotations (N, 3, 3)) in the frame of
    ``global2ego`` (4x4): centres with the full 3-D transform, yaw = heading of the box's x axis
    (counter-clockwise from the frame's +x)."""
    if not len(centers):
        return np.zeros((0, 4))
    rot = global2ego[:3, :3]
    local = centers @ rot.T + global2ego[:3, 3]
    heading = rotations[:, :, 0] @ rot.T
    return np.c_[local, np.arctan2(heading[:, 1], heading[:, 0])]


def annotation_velocities(ann: AnnotationTable, rows: np.ndarray, sample_timestamps_us: np.ndarray,
                          max_time_diff_s: float = MAX_TIME_DIFF_S) -> np.ndarray:
    """Global velocities (N, 3) m/s of annotations with the devkit's ``box_velocity`` rule.

    Difference of the centres of the previous and next annotations of the instance over their sample
    timestamps (centred); at a track end the current annotation replaces the missing neighbour (one-sided).
    NaN for an instance with a single annotation, or when the time span exceeds ``max_time_diff_s`` (twice
    that for a centred difference). Times are ``1e-6 * timestamp`` per sample, subtracted, as in the devkit.
    ``sample_timestamps_us``: the timestamps of ``records["sample"]`` (the rows ``ann.sample`` names).
    """
    prev, nxt = ann.prev[rows], ann.next[rows]
    has_prev, has_next = prev >= 0, nxt >= 0
    first, last = np.where(has_prev, prev, rows), np.where(has_next, nxt, rows)
    displacement = ann.translation_m[last] - ann.translation_m[first]
    time_diff = (1e-6 * sample_timestamps_us[ann.sample[last]].astype(np.float64)
                 - 1e-6 * sample_timestamps_us[ann.sample[first]].astype(np.float64))
    limit = np.where(has_prev & has_next, 2.0 * max_time_diff_s, max_time_diff_s)
    with np.errstate(divide="ignore", invalid="ignore"):   # equal timestamps: inf / NaN, as numpy gives the devkit
        velocity = displacement / time_diff[:, None]
    velocity[~(has_prev | has_next) | (time_diff > limit)] = np.nan
    return velocity


def _future_samples(tables: NuScenesTables, sample: dict) -> list[dict]:
    """The next samples of the scene, step 1..6 (following ``sample.next``)."""
    out = []
    token = sample["next"]
    for _ in range(NUM_FUTURE):
        if not token:
            break
        out.append(tables.get("sample", token))
        token = out[-1]["next"]
    return out


def _future_rows(ann: AnnotationTable, rows: np.ndarray, owner: np.ndarray, timeline: Sequence[int]) -> np.ndarray:
    """(N, 6) rows of the instances' next annotations placed by step (−1 where none). ``owner``: the position
    in ``timeline`` (rows of ``records["sample"]`` in time order) of each row's sample; the ``next`` chain is
    followed while each annotation lies on a later one of the owner's next 6 samples."""
    out = np.full((len(rows), NUM_FUTURE), -1, dtype=np.int64)
    if not len(rows):
        return out
    position_of = {r: i for i, r in enumerate(timeline)}
    current = rows.astype(np.int64)
    last_step = np.zeros(len(rows), dtype=np.int64)
    alive = np.ones(len(rows), dtype=bool)
    for _ in range(NUM_FUTURE):
        nxt = np.where(alive, ann.next[current], -1)
        alive &= nxt >= 0
        samples = ann.sample[np.maximum(nxt, 0)].tolist()
        position = np.fromiter(map(position_of.get, samples, repeat(-1)), dtype=np.int64, count=len(samples))
        step = position - owner
        alive &= (position >= 0) & (step > last_step) & (step <= NUM_FUTURE)
        if not alive.any():
            break
        idx = np.flatnonzero(alive)
        out[idx, step[idx] - 1] = nxt[idx]
        last_step[idx], current[idx] = step[idx], nxt[idx]
    return out
