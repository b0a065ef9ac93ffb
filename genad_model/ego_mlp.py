"""The ego-MLP baseline: a planner that sees only the ego's own status and the driving command.

In the spirit of AD-MLP (Zhai et al., 2023): no camera, no map, no agents, so it shows how far ego status
alone gets on a dataset. It lives on the model side (it needs torch); ``genad-eval baseline ego-mlp`` calls
:func:`write_ego_mlp`.

Inputs: :data:`FEATURES`, 24 values per keyframe, in the keyframe's ego frame (x forward, y left, z up; yaw
counter-clockwise). Output: the ego origin's positions at t + 0.5 ... 3.0 s (6 × (x, y), m, ego frame).

Why it stays sane on small training sets (nuScenes mini, a demo world):

* Continuous inputs are centred and divided by ``max(std, floor)``, with a physical floor per feature (1 m/s,
  0.5 m/s², 0.05 rad/s, 1 m, 0.05 rad): a feature that barely varies in training is not blown up at test time.
  0/1 inputs (masks, the command one-hot) are centred only. A feature that never varies in training (a
  command that never occurs) is ignored: the network could not have learnt what it does.
* The outputs are standardised positions (the training futures' mean and standard deviation per step and
  axis, the latter at least 1 m), so that the network need not grow large weights to reach 30 m.
* At inference the plan's offset from the constant-velocity path ``t_k · v`` is clipped, per step and axis, to
  the range of the true futures' offsets in training: the plan is never further from constant velocity than
  the largest correction the training set taught.

Tried and left out, on 9 synthetic worlds (8 with 6 train scenes, one with 33): predicting the offset from
constant velocity instead of the positions (mean L2 at 3 s over the worlds and 3 seeds 1.51 m against 1.34 m),
and early stopping on held-out train scenes (worse with 6 scenes, no change with 33).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import torch

from genad_data.shards.schema import FUTURE_TIMES_S
from genad_eval.baselines import path_in_frame
from genad_eval.ground_truth import SampleGT, load_ground_truth
from genad_eval.prediction_writer import shards_meta, write_predictions
from genad_eval.predictions import FORMAT, VERSION

_HISTORY_S: Final[tuple[str, ...]] = ("-2.0", "-1.5", "-1.0", "-0.5")

#: The inputs in order: (name, units, scale floor). All in the keyframe's ego frame. A floor of ``None`` marks
#: a 0/1 input, which is centred but not scaled. History poses are zero where the history mask is 0.
FEATURES: Final[tuple[tuple[str, str, float | None], ...]] = (
    ("velocity x", "m/s", 1.0), ("velocity y", "m/s", 1.0),
    ("acceleration x", "m/s^2", 0.5), ("acceleration y", "m/s^2", 0.5),
    ("yaw rate", "rad/s", 0.05),
    *((f"history {c} at t{t} s", u, f) for t in _HISTORY_S for c, u, f in (("x", "m", 1.0), ("y", "m", 1.0),
                                                                            ("yaw", "rad", 0.05))),
    *((f"history mask at t{t} s", "0/1", None) for t in _HISTORY_S),
    ("command right", "0/1", None), ("command left", "0/1", None), ("command straight", "0/1", None),
)
TIMES_S: Final[np.ndarray] = np.asarray(FUTURE_TIMES_S)


def ego_status_features(g: SampleGT) -> np.ndarray:
    """The (24,) inputs of one keyframe, in the order and units of :data:`FEATURES`."""
    hist = np.where(g.ego_history_mask[:, None], g.ego_history_poses, 0.0).ravel()
    return np.concatenate([g.ego_velocity, g.ego_acceleration, [g.ego_yaw_rate], hist,
                           g.ego_history_mask.astype(np.float64), np.eye(3)[g.command]])


def constant_velocity_path(g: SampleGT) -> np.ndarray:
    """(6, 2) ego-origin positions (m, ego frame) if the ego keeps its current velocity."""
    return TIMES_S[:, None] * np.asarray(g.ego_velocity)[None, :2]


def normalisation(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, inv_scale)`` for training inputs ``x`` (N, 24): the network reads ``(x - mean) * inv_scale``.

    ``inv_scale`` is ``1 / max(std, floor)`` for continuous features, 1 for 0/1 features and 0 for any feature
    that is constant over the training set."""
    mean, std = x.mean(0), x.std(0)
    binary = np.array([f is None for _, _, f in FEATURES])
    floors = np.array([1.0 if f is None else f for _, _, f in FEATURES])
    inv = np.where(binary, 1.0, 1.0 / np.maximum(std, floors))
    return mean, np.where(std > 1e-9, inv, 0.0)


#: The network outputs future positions standardised by their training mean and standard deviation (per step
#: and axis); the deviation is floored at this (m).
POSITION_SCALE_FLOOR_M: Final[float] = 1.0


@dataclass
class EgoMLP:
    """A fitted ego-MLP: the network, its input and output normalisation, and the training range of the true
    futures' offsets from constant velocity (m)."""

    net: torch.nn.Module       # (N, 24) normalised inputs -> (N, 12) standardised positions
    mean: np.ndarray           # (24,) feature means
    inv_scale: np.ndarray      # (24,)
    target_mean: np.ndarray    # (6, 2) m, mean future position in training
    target_scale: np.ndarray   # (6, 2) m, its standard deviation, at least POSITION_SCALE_FLOOR_M
    offset_low: np.ndarray     # (6, 2) m, smallest offset of a true future from constant velocity in training
    offset_high: np.ndarray    # (6, 2) m, largest

    def raw(self, samples: list[SampleGT]) -> np.ndarray:
        """(N, 6, 2) the network's positions (m, ego frame), unclipped."""
        x = np.stack([ego_status_features(g) for g in samples])
        with torch.no_grad():
            out = self.net(torch.tensor((x - self.mean) * self.inv_scale, dtype=torch.float32))
        return out.view(-1, 6, 2).double().numpy() * self.target_scale + self.target_mean

    def predict(self, samples: list[SampleGT]) -> np.ndarray:
        """(N, 6, 2) planned ego-origin positions (m, ego frame): the network's, their offset from constant
        velocity clipped to the training range."""
        cv = np.stack([constant_velocity_path(g) for g in samples])
        return cv + np.clip(self.raw(samples) - cv, self.offset_low, self.offset_high)


def _targets(items: list[SampleGT]) -> tuple[np.ndarray, np.ndarray]:
    """The future positions (N, 6, 2) m, ego frame, 0 at missing steps, and the future masks (N, 6)."""
    y = np.stack([np.where(g.ego_future_mask[:, None], g.ego_future_poses[:, :2], 0.0) for g in items])
    return y, np.stack([g.ego_future_mask for g in items])


def _offset_range(y: np.ndarray, mask: np.ndarray, cv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(6, 2) lowest and highest offset (m) of the true future ``y`` from the constant-velocity path ``cv``
    (both (N, 6, 2)) per step and axis over the valid steps, widened to include 0."""
    offset = y - cv
    valid = mask[..., None]
    return (np.minimum(np.where(valid, offset, np.inf).min(0, initial=np.inf), 0.0),
            np.maximum(np.where(valid, offset, -np.inf).max(0, initial=-np.inf), 0.0))


def fit_ego_mlp(train: dict[str, SampleGT], seed: int = 0, epochs: int = 1000, hidden: int = 128,
                lr: float = 3e-3, weight_decay: float = 1e-2) -> EgoMLP:
    """Fit the ego-MLP (24 → hidden → hidden → 12, full-batch AdamW, L1 in metres on the valid future
    positions). ValueError without any sample with a future."""
    items = [train[t] for t in sorted(train) if train[t].ego_future_mask.any()]
    if not items:
        raise ValueError("no training sample with a future to fit the ego-MLP on")
    torch.manual_seed(seed)
    x = np.stack([ego_status_features(g) for g in items])
    mean, inv_scale = normalisation(x)
    y, mask = _targets(items)
    n_valid = np.maximum(mask.sum(0), 1)[:, None]
    y_mean = (y * mask[..., None]).sum(0) / n_valid
    y_scale = np.fmax(np.sqrt((((y - y_mean) * mask[..., None]) ** 2).sum(0) / n_valid), POSITION_SCALE_FLOOR_M)

    z = torch.tensor((x - mean) * inv_scale, dtype=torch.float32)
    y_t, m_t = torch.tensor(y, dtype=torch.float32), torch.tensor(mask, dtype=torch.float32)
    mean_t, scale_t = torch.tensor(y_mean, dtype=torch.float32), torch.tensor(y_scale, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(z.shape[1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.ReLU(), torch.nn.Linear(hidden, 12))
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    for _ in range(epochs):
        pred = net(z).view(-1, 6, 2) * scale_t + mean_t
        loss = ((pred - y_t).abs().sum(-1) * m_t).sum() / m_t.sum()   # L1 (m) per valid step
        opt.zero_grad()
        loss.backward()
        opt.step()
    cv = np.stack([constant_velocity_path(g) for g in items])
    return EgoMLP(net.eval(), mean, inv_scale, y_mean, y_scale, *_offset_range(y, mask, cv))


def ego_mlp(train: dict[str, SampleGT], gt: dict[str, SampleGT], frame: str = "ego", seed: int = 0) -> dict:
    """Fit on ``train`` and plan every sample of ``gt``: the predictions document (plans in ``frame``)."""
    model = fit_ego_mlp(train, seed)
    tokens = list(gt)
    paths = model.predict([gt[t] for t in tokens]) if tokens else np.zeros((0, 6, 2))
    results = {t: {"plan": path_in_frame(gt[t], p, frame).tolist()} for t, p in zip(tokens, paths)}
    return {"meta": {"format": FORMAT, "version": VERSION, "method": "ego-mlp", "frame": frame,
                     "uses_ego_status": True, "uses_gt_command": True}, "results": results}


def write_ego_mlp(shards_path: Path | str, out_path: Path | str, split: str = "val", frame: str = "ego",
                  seed: int = 0, train_shards_path: Path | str | None = None) -> int:
    """Fit on the train split of ``train_shards_path`` (default: the same shards), plan the samples of ``split``
    of ``shards_path`` and write them to ``out_path`` at full precision with ``meta.shards`` naming
    ``shards_path``; returns the number of samples written. ShardError when there is no train split."""
    from genad_data.shards.reader import ShardError

    train_path = shards_path if train_shards_path is None else train_shards_path
    gt = load_ground_truth(shards_path, split)
    train = load_ground_truth(train_path, "train")
    if not any(g.ego_future_mask.any() for g in train.values()):
        raise ShardError(f"{train_path}: no train split (with a future) to fit the ego-MLP on")
    doc = ego_mlp(train, gt, frame, seed)
    write_predictions(out_path, {**doc["meta"], "shards": shards_meta(shards_path)}, doc["results"])
    return len(doc["results"])
