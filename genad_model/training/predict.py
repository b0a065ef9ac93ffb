"""A trained GenAD → ``predictions.json``: every scene of a split walked in time order with the cached BEV.

As upstream's test mode, each keyframe's BEV is computed once, from its own images, with the previous keyframe's
BEV (aligned by the ego motion between the two) in its temporal self-attention; the first keyframe of a scene
starts without one. Scenes are processed ``batch_size`` at a time, side by side. The file is written through the
evaluator's writer (``genad_eval.prediction_writer``), meta first, so that ``genad-eval score`` reads it in
parallel and finds the shards it was predicted from.
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from genad_data.shards.reader import Shards
from genad_eval.prediction_format import MAX_COORDINATE
from genad_eval.prediction_writer import AgentRecords, MapRecords, PredictionWriter
from genad_model.model import GenAD
from genad_model.training.config import check_at_least
from genad_model.training.data import DataConfig, ShardDataset, collate
from genad_model.training.decode import DecodedSample, decode


class PredictionFailed(ValueError):
    """A prediction that cannot be written (non-finite output), naming the sample token."""


@dataclass(frozen=True)
class PredictSettings:
    """How to predict. ``latent``: ``"mean"`` (the prior mean) or ``"samples"`` (the mean of ``samples`` draws
    from the prior with ``seed``)."""

    split: str = "val"
    latent: str = "mean"
    samples: int = 1
    seed: int = 0
    decimals: int | None = 3
    batch_size: int = 4          # scenes side by side
    top_agents: int = 100
    top_map: int = 50
    max_scenes: int | None = None
    workers: int = 0

    def __post_init__(self) -> None:
        if self.split not in ("train", "val", "test", "all"):
            raise ValueError(f"split must be train, val, test or all, got {self.split!r}")
        if self.latent not in ("mean", "samples"):
            raise ValueError(f"latent must be 'mean' or 'samples', got {self.latent!r}")
        check_at_least(self, "", {"samples": 1, "batch_size": 1, "top_agents": 1, "top_map": 1, "max_scenes": 1,
                                  "decimals": 0, "workers": 0, "seed": 0}, optional=("max_scenes", "decimals"))


def ego_motion_between(prev_ego2global: np.ndarray, ego2global: np.ndarray) -> np.ndarray:
    """(x m, y m, yaw rad) of the current ego pose in the previous keyframe's ego frame."""
    t = np.linalg.inv(prev_ego2global) @ ego2global
    return np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])


def scene_sequences(shards: Shards, split: str, max_scenes: int | None = None) -> list[list[dict]]:
    """The split's scenes (shard order) as lists of {token, motion (3,), prev_valid}, in time order."""
    table = shards.read(columns=["sample_token", "scene_token", "index_in_scene", "ego2global"], split=split)
    tokens = table.column("sample_token").to_pylist()
    scenes = table.column("scene_token").to_pylist()
    index = table.column("index_in_scene").to_numpy()
    poses = np.asarray(table.column("ego2global").to_pylist(), dtype=np.float64).reshape(-1, 4, 4)
    order: dict[str, list[int]] = {}
    for row, scene in enumerate(scenes):
        order.setdefault(scene, []).append(row)
    sequences = []
    for rows in order.values():
        rows = sorted(rows, key=lambda r: index[r])
        seq = []
        for j, r in enumerate(rows):
            prev = rows[j - 1] if j > 0 and index[rows[j - 1]] == index[r] - 1 else None
            seq.append({"token": tokens[r], "row": r, "prev_valid": prev is not None,
                        "motion": np.zeros(3) if prev is None else ego_motion_between(poses[prev], poses[r])})
        sequences.append(seq)
    return sequences[:max_scenes] if max_scenes is not None else sequences


def predict_to_file(model: GenAD, shards_path: Path, out_path: Path, settings: PredictSettings, meta: dict,
                    device: torch.device | str = "cpu", progress: bool = True) -> int:
    """Write the predictions of ``model`` for the split to ``out_path``; returns the number of samples."""
    from tqdm import tqdm

    shards = Shards.open(shards_path)
    cfg = model.config
    dataset = ShardDataset(shards_path, settings.split, DataConfig.from_model(cfg.replace(history_frames=0),
                                                                              train=False))
    position = {t: i for i, t in enumerate(dataset.index.tokens)}
    sequences = scene_sequences(shards, settings.split, settings.max_scenes)
    total = sum(len(s) for s in sequences)
    if total == 0:
        counts = Counter(shards.read(columns=["split"]).column("split").to_pylist())
        present = ", ".join(f"{name} {counts[name]}" for name in ("train", "val", "test") if counts[name]) or "none"
        raise PredictionFailed(f"{shards_path}: the '{settings.split}' split has no keyframes (keyframes by split: "
                               f"{present}); nothing was written")
    was_training = model.training
    model.eval()
    sample_mode = settings.latent == "samples"
    draws = settings.samples if sample_mode else 1
    if model.prior is not None:
        model.prior.sample_at_inference = sample_mode
    bar = tqdm(total=total, desc="predict", unit="sample", disable=not progress, dynamic_ncols=True)
    written = 0
    try:
        with PredictionWriter(out_path, meta, decimals=settings.decimals) as writer, torch.no_grad():
            for start in range(0, len(sequences), settings.batch_size):
                group = sequences[start:start + settings.batch_size]
                prev_bev: dict[int, torch.Tensor] = {}
                for t in range(max(len(s) for s in group)):
                    active = [g for g, s in enumerate(group) if t < len(s)]
                    entries = [group[g][t] for g in active]
                    loader_batch = collate([dataset[position[e["token"]]] for e in entries])
                    batch = loader_batch.to_batch(device, with_targets=False)
                    motion = torch.tensor(np.stack([e["motion"] for e in entries]), dtype=batch.ego_motion.dtype,
                                          device=batch.ego_motion.device)[:, None]
                    valid = torch.tensor([e["prev_valid"] and g in prev_bev for g, e in zip(active, entries)],
                                         device=batch.prev_valid.device)[:, None]
                    dim = cfg.dim
                    cells = cfg.geometry.bev_h * cfg.geometry.bev_w
                    cached = torch.stack([prev_bev.get(g, torch.zeros(cells, dim, device=batch.ego_motion.device))
                                          for g in active])
                    batch = _with(batch, ego_motion=motion, prev_valid=valid)
                    plans, trajs, out = [], [], None
                    for k in range(draws):
                        gen = torch.Generator().manual_seed(settings.seed * 1_000_003 + k) if sample_mode else None
                        out = model(batch, generator=gen, prev_bev=cached)
                        plans.append(out.plan_xy)
                        trajs.append(out.agent_trajectories_xy)
                    plan = torch.stack(plans).mean(0)
                    traj = torch.stack(trajs).mean(0)
                    for g, row in zip(active, out.bev):
                        prev_bev[g] = row
                    for e, d in zip(entries, decode(out, settings.top_agents, settings.top_map, plan, traj)):
                        add_decoded(writer, e["token"], d)
                        written += 1
                    bar.update(len(entries))
    finally:
        bar.close()
        model.train(was_training)
        if model.prior is not None:
            model.prior.sample_at_inference = cfg.trajectory.sample_at_inference
    return written


def add_decoded(writer: PredictionWriter, token: str, d: DecodedSample) -> None:
    """Write one decoded sample (ego frame) to ``writer``; a non-finite value is refused, naming the token."""
    _check_finite(token, d)
    writer.add(token, plan=d.plan_xy,
               agents=AgentRecords(center=d.agent_box[:, :3], size_wlh=d.agent_box[:, 3:6], yaw=d.agent_box[:, 6],
                                   velocity=d.agent_box[:, 7:9], label=d.agent_label, score=d.agent_score,
                                   trajectories=d.agent_trajectories,
                                   trajectory_scores=d.agent_trajectory_scores),
               map=MapRecords(label=d.map_label, score=d.map_score, points=d.map_points))


def _with(batch, **changes):
    return dataclasses.replace(batch, **changes)


def _check_finite(token: str, d) -> None:
    for name in ("plan_xy", "agent_box", "agent_score", "agent_trajectories", "agent_trajectory_scores", "map_score"):
        if not np.all(np.isfinite(getattr(d, name))):
            raise PredictionFailed(f"sample {token}: the network output {name} is not finite (NaN or inf); "
                                   f"nothing was written")
    if not all(np.all(np.isfinite(p)) for p in d.map_points):
        raise PredictionFailed(f"sample {token}: the network output map_points is not finite; nothing was written")
    for name in ("plan_xy", "agent_trajectories"):
        worst = float(np.abs(getattr(d, name)).max(initial=0.0))
        if worst > MAX_COORDINATE:
            raise PredictionFailed(f"sample {token}: the network output {name} reaches {worst:.3g} m, beyond the "
                                   f"predictions format's ±{MAX_COORDINATE:g} m (is the checkpoint trained?); "
                                   f"nothing was written")


def load_model(checkpoint: Path | str, device: torch.device | str = "cpu") -> tuple[GenAD, dict]:
    """The GenAD of a checkpoint (its own configuration, weights loaded, eval mode) and the checkpoint dict."""
    from genad_model.config import GenADConfig
    from genad_model.training.checkpoint import load_checkpoint
    from genad_model.training.distributed import require_device

    require_device(torch.device(device).type)
    ckpt = load_checkpoint(checkpoint)
    cfg = GenADConfig.from_dict(ckpt["config"])
    # the weights come from the checkpoint: do not read the backbone's pretrained file again
    model = GenAD(cfg.replace(backbone=dataclasses.replace(cfg.backbone, pretrained_path=None)))
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), ckpt
