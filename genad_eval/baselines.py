"""Reference planners and an oracle that write ``predictions.json``.

* ``stationary``: the ego stays where it is.
* ``constant-velocity``: the ego keeps its current velocity (from the ego state: CAN bus or poses).
* ``ego-mlp``: an MLP on ego status only (velocity, acceleration, yaw rate, history, driving command), in the
  spirit of AD-MLP; trained on the train split in seconds. It sees no sensor, so it shows how far ego status
  alone gets on a dataset.
* ``oracle``: copies the ground truth the evaluation scores: the plan, the boxes of the detection classes
  with at least one LiDAR or radar point (with their futures), and the map cut to the 60 m × 30 m patch; its
  scores are perfect except where a protocol's own quirk prevents it (docs/evaluation.md lists them).

Each function returns the document as dicts; ``write_baseline`` predicts on a split of the shards and writes
it through genad_eval.prediction_writer (full precision, ``meta.shards`` naming the shards).
"""
from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np

from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_eval import map_ap
from genad_eval.frames import eval_from_ego, gt_plan_path, points_to, yaws_to
from genad_eval.ground_truth import SampleGT, load_ground_truth
from genad_eval.map_ap import clip_gt_map
from genad_eval.prediction_writer import shards_meta, write_predictions
from genad_eval.predictions import FORMAT, VERSION

BASELINES: Final[tuple[str, ...]] = ("stationary", "constant-velocity", "ego-mlp", "oracle")
STEP_S: Final[float] = 0.5
TIMES_S: Final[np.ndarray] = STEP_S * np.arange(1, 7)


def _document(method: str, frame: str, results: dict, uses_ego_status: bool) -> dict:
    return {"meta": {"format": FORMAT, "version": VERSION, "method": method, "frame": frame,
                     "uses_ego_status": uses_ego_status, "uses_gt_command": method == "ego-mlp"},
            "results": results}


def _filled(path: np.ndarray, mask: np.ndarray, start: np.ndarray) -> np.ndarray:
    """A (6, 2) path with missing steps repeating the last valid position (``start`` before any)."""
    out = np.empty((6, 2))
    last = start
    for k in range(6):
        if mask[k]:
            last = path[k]
        out[k] = last
    return out


def _path_in_frame(gt: SampleGT, path_ego: np.ndarray, frame: str) -> np.ndarray:
    """Positions of the reference point for ego-origin positions (6, 2) with the ego keeping its heading."""
    r = eval_from_ego(gt, frame)
    ref = np.zeros(2) if frame == "ego" else gt.lidar2ego[:2, 3]
    return points_to(r, path_ego + ref)


def stationary(gt: dict[str, SampleGT], frame: str = "ego") -> dict:
    results = {t: {"plan": _path_in_frame(g, np.zeros((6, 2)), frame).tolist()} for t, g in gt.items()}
    return _document("stationary", frame, results, uses_ego_status=False)


def constant_velocity(gt: dict[str, SampleGT], frame: str = "ego") -> dict:
    results = {t: {"plan": _path_in_frame(g, TIMES_S[:, None] * g.ego_velocity[None, :], frame).tolist()}
               for t, g in gt.items()}
    return _document("constant-velocity", frame, results, uses_ego_status=True)


def oracle(gt: dict[str, SampleGT], frame: str = "ego") -> dict:
    results = {}
    for token, g in gt.items():
        r = eval_from_ego(g, frame)
        start = points_to(r, (np.zeros(2) if frame == "ego" else g.lidar2ego[:2, 3])[None])[0]
        entry = {"plan": _filled(gt_plan_path(g, frame), g.ego_future_mask, start).tolist()}
        agents = []
        centers = points_to(r, g.box_center) if len(g.box_center) else np.zeros((0, 3))
        yaws = yaws_to(r, g.box_yaw)
        vel = np.nan_to_num(g.box_velocity).reshape(-1, 2) @ r[:2, :2].T   # velocities rotate only
        # The boxes the evaluation can score: detection classes with at least one LiDAR or radar point.
        evaluable = (g.box_label >= 0) & (g.box_num_lidar_pts + g.box_num_radar_pts > 0)
        for i in np.flatnonzero(evaluable):
            # Future centres at the current centre's height, moved with the full 3-D transform (as the
            # motion ground truth is), so that a tilted LiDAR gives exactly the same positions.
            fut_ego = np.column_stack([g.box_future_poses[i][:, :2], np.full(6, g.box_center[i][2])])
            fut = points_to(r, fut_ego)[:, :2]
            agents.append({"center": centers[i].tolist(), "size": g.box_size_wlh[i].tolist(), "yaw": float(yaws[i]),
                           "velocity": vel[i].tolist(), "label": DETECTION_CLASSES[int(g.box_label[i])], "score": 1.0,
                           **({"attribute": g.box_attribute[i]} if g.box_attribute[i] else {}),
                           "trajectories": [_filled(fut, g.box_future_mask[i], centers[i][:2]).tolist()],
                           "trajectory_scores": [1.0]})
        entry["agents"] = agents
        # The map as the evaluator sees it: cut to the 60 m × 30 m patch of the map protocol.
        entry["map"] = [{"label": MAP_CLASSES[c], "score": 1.0, "points": p.tolist()}
                        for c, p in clip_gt_map(g, frame, map_ap.VAD)]
        results[token] = entry
    return _document("oracle", frame, results, uses_ego_status=False)


# ---------------------------------------------------------------------------------------------- ego-MLP

def ego_status_features(g: SampleGT) -> np.ndarray:
    """Inputs of the ego-MLP (ego frame): velocity (2), acceleration (2), yaw rate, history poses (4 × 3)
    with their mask, and the driving command one-hot (3) — 25 values."""
    hist = np.where(g.ego_history_mask[:, None], g.ego_history_poses, 0.0).ravel()
    cmd = np.eye(3)[g.command]
    return np.concatenate([g.ego_velocity, g.ego_acceleration, [g.ego_yaw_rate], hist,
                           g.ego_history_mask.astype(np.float64), cmd])


def train_ego_mlp(train: dict[str, SampleGT], seed: int = 0, epochs: int = 300):
    """Fit the ego-MLP (25 → 128 → 128 → 12, L1 loss on the valid future steps of the ego origin)."""
    import torch

    torch.manual_seed(seed)
    items = [g for g in train.values() if g.ego_future_mask.any()]
    x = torch.tensor(np.stack([ego_status_features(g) for g in items]), dtype=torch.float32)
    y = torch.tensor(np.stack([np.where(g.ego_future_mask[:, None], g.ego_future_poses[:, :2], 0.0) for g in items]),
                     dtype=torch.float32)
    m = torch.tensor(np.stack([g.ego_future_mask for g in items]), dtype=torch.float32)
    mean, std = x.mean(0), x.std(0).clamp_min(1e-3)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 128), torch.nn.ReLU(), torch.nn.Linear(128, 128),
                              torch.nn.ReLU(), torch.nn.Linear(128, 12))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(epochs):
        pred = net((x - mean) / std).view(-1, 6, 2)
        loss = ((pred - y).abs().sum(-1) * m).sum() / m.sum().clamp_min(1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval(), mean, std


def ego_mlp(train: dict[str, SampleGT], gt: dict[str, SampleGT], frame: str = "ego", seed: int = 0) -> dict:
    import torch

    net, mean, std = train_ego_mlp(train, seed)
    tokens = list(gt)
    with torch.no_grad():
        x = torch.tensor(np.stack([ego_status_features(gt[t]) for t in tokens]), dtype=torch.float32)
        paths = net((x - mean) / std).view(-1, 6, 2).double().numpy()
    results = {t: {"plan": _path_in_frame(gt[t], p, frame).tolist()} for t, p in zip(tokens, paths)}
    return _document("ego-mlp", frame, results, uses_ego_status=True)


# ---------------------------------------------------------------------------------------------- writing

def write_baseline(name: str, shards_path: Path | str, out_path: Path | str, split: str = "val",
                   frame: str = "ego", seed: int = 0) -> int:
    """Predict the samples of ``split`` of the shards with baseline ``name`` (one of BASELINES; ego-mlp trains
    on the train split) and write them to ``out_path`` at full precision, with ``meta.shards`` naming the
    shards; returns the number of samples written. ShardError when there is no train split for ego-mlp."""
    from genad_data.shards.reader import ShardError

    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r} (expected one of {', '.join(BASELINES)})")
    gt = load_ground_truth(shards_path, split)
    if name == "ego-mlp":
        train = load_ground_truth(shards_path, "train")
        if not train:
            raise ShardError(f"{shards_path}: no train split to fit the ego-MLP on")
        doc = ego_mlp(train, gt, frame, seed)
    else:
        doc = {"stationary": stationary, "constant-velocity": constant_velocity, "oracle": oracle}[name](gt, frame)
    write_predictions(out_path, {**doc["meta"], "shards": shards_meta(shards_path)}, doc["results"])
    return len(doc["results"])
