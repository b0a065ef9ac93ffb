"""Box columns of a keyframe: every annotation of the sample in the keyframe's ego frame.

Frames: annotations are stored box → global (``translation`` = geometric centre, ``rotation`` [w, x, y, z]);
``ego2global`` is the ego pose of the sample's LIDAR_TOP keyframe (``genad_data.convert.ego.keyframe_ego2global``).
Centres use the full 3-D inverse pose; the yaw is that of the box's x (length) axis in the ego frame,
counter-clockwise from ego +x (the devkit's ``quaternion_yaw`` of the ego-frame orientation). Sizes are
(w, l, h) as stored. Metres, radians, m/s.
"""
from __future__ import annotations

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
    """The ``box_*`` columns of ``sample``: one entry per annotation, in file order.

    ``box_velocity_mps``: the devkit's ``box_velocity`` (see ``annotation_velocities``) with z dropped and rotated
    (rotation only) into the ego frame, as VAD does; NaN where the devkit gives NaN.
    ``box_future_poses`` / ``box_future_mask``: the instance's annotations at the next 6 samples of the scene
    (followed through ``next``), each as (x, y, yaw) in the *current* ego frame; a step is placed by its
    sample (step s = the s-th next sample), so a step with no annotation — after the track ends, or in a gap
    of the track — has mask False and zeros. Without gaps this is VAD's "follow next up to 6 times".
    ``box_future_z_m``: the heights of the same future centres (current ego frame), 0 where the mask is False.

    A sample whose boxes read a bad annotation (its own, their ``prev``/``next`` neighbours or their future
    annotations) raises that annotation's problem (``AnnotationTable.problems``).
    """
    tables.check_sample(sample)      # a bad annotation of the sample (lenient load): skipped, not dropped
    ann = tables.annotations
    global2ego = np.linalg.inv(np.asarray(ego2global, dtype=np.float64))
    rows = ann.rows_of_sample(tables.sample_row[sample["token"]])
    futures = _future_rows(ann, rows, _future_sample_rows(tables, sample))
    ann.raise_first_problem(_read_rows(ann, rows, futures))
    current = _poses_in(ann, rows, global2ego)
    valid = futures >= 0
    future_poses = np.zeros((len(rows), NUM_FUTURE, 4))
    future_poses[valid] = _poses_in(ann, futures[valid], global2ego)
    velocities = annotation_velocities(ann, rows, tables.sample_timestamps_us)
    velocities[:, 2] = 0.0
    velocities_ego = (velocities @ global2ego[:3, :3].T)[:, :2]
    categories = _categories(tables, rows)
    attributes = [tables.records["attribute"][a]["name"] if a >= 0 else "" for a in ann.attribute[rows].tolist()]
    return {
        "box_category": categories,
        "box_label": [_LABEL_OF.get(CATEGORY_TO_DETECTION.get(c, ""), -1) for c in categories],
        "box_attribute": attributes,
        "box_visibility": ann.visibility[rows].tolist(),
        "box_center_m": current[:, :3].tolist(),
        "box_size_wlh_m": ann.size_wlh_m[rows].tolist(),
        "box_yaw_rad": current[:, 3].tolist(),
        "box_velocity_mps": velocities_ego.tolist(),
        "box_num_lidar_pts": ann.num_lidar_pts[rows].tolist(),
        "box_num_radar_pts": ann.num_radar_pts[rows].tolist(),
        "box_instance_token": [ann.instance_token[i] for i in rows.tolist()],
        "box_future_poses": future_poses[:, :, [0, 1, 3]].reshape(len(rows), 3 * NUM_FUTURE).tolist(),
        "box_future_mask": valid.tolist(),
        "box_future_z_m": future_poses[:, :, 2].tolist(),
    }


def _read_rows(ann: AnnotationTable, rows: np.ndarray, futures: np.ndarray) -> np.ndarray:
    """The annotation rows a sample's boxes read: its own, their neighbours (velocity) and their futures."""
    read = np.concatenate([rows, ann.prev[rows], ann.next[rows], futures.ravel()])
    return read[read >= 0]


def _poses_in(ann: AnnotationTable, rows: np.ndarray, global2ego: np.ndarray) -> np.ndarray:
    """(N, 4) x, y, z, yaw of the annotations' boxes in the frame of ``global2ego`` (4x4): centres with the
    full 3-D transform, yaw = heading of the box's x axis (counter-clockwise from the frame's +x)."""
    if not len(rows):
        return np.zeros((0, 4))
    centers = ann.translation_m[rows]
    rotations = quaternions_to_matrices(ann.rotation_wxyz[rows])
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


def _future_sample_rows(tables: NuScenesTables, sample: dict) -> np.ndarray:
    """Rows (of ``records["sample"]``) of the next samples of the scene, step 1..6 (following ``sample.next``)."""
    out = []
    token = sample["next"]
    for _ in range(NUM_FUTURE):
        if not token:
            break
        out.append(tables.sample_row.get(token, -1))
        token = tables.get("sample", token)["next"]
    return np.array(out, dtype=np.int64)


def _future_rows(ann: AnnotationTable, rows: np.ndarray, future_samples: np.ndarray) -> np.ndarray:
    """(N, 6) rows of the instances' next annotations placed by step (−1 where none): the ``next`` chain is
    followed while each annotation lies on a later one of the next 6 samples."""
    out = np.full((len(rows), NUM_FUTURE), -1, dtype=np.int64)
    if not len(rows) or not len(future_samples):
        return out
    current = rows.astype(np.int64)
    last_step = np.zeros(len(rows), dtype=np.int64)
    alive = np.ones(len(rows), dtype=bool)
    for _ in range(NUM_FUTURE):
        nxt = np.where(alive, ann.next[current], -1)
        alive &= nxt >= 0
        sample = ann.sample[np.maximum(nxt, 0)]
        match = (sample[:, None] == future_samples[None, :]) & alive[:, None]
        step = np.where(match.any(axis=1), match.argmax(axis=1) + 1, 0)
        alive &= step > last_step
        if not alive.any():
            break
        idx = np.flatnonzero(alive)
        out[idx, step[idx] - 1] = nxt[idx]
        last_step[idx], current[idx] = step[idx], nxt[idx]
    return out


def _categories(tables: NuScenesTables, rows: np.ndarray) -> list[str]:
    names = tables.instance_category
    out = [names[i] for i in tables.annotations.instance[rows].tolist()]
    for k, name in enumerate(out):
        if name is None:     # a category that is missing: the record lookup names it
            tables.category_of(tables.annotations[int(rows[k])])
    return out
