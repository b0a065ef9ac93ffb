"""The ego-MLP baseline: sane with a command never seen in training, learns a linear future, writes through the CLI."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from cli.eval import main as genad_eval
from genad_eval import baselines
from genad_data.shards.reader import ShardError
from genad_eval.ground_truth import load_ground_truth
from genad_model.ego_mlp import (FEATURES, constant_velocity_path, ego_status_features, fit_ego_mlp, normalisation,
                                 write_ego_mlp)

T = 0.5 * np.arange(1, 7)          # future times (s)
T_HIST = -0.5 * np.arange(4, 0, -1)  # history times (s): -2.0 ... -0.5
RIGHT, LEFT, STRAIGHT = 0, 1, 2


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _sample(scene: str, v: np.ndarray, a: np.ndarray, command: int, curve: float = 0.0) -> SimpleNamespace:
    """A keyframe (ego frame, m, s) whose ego moves with constant acceleration ``a`` from velocity ``v``, plus a
    sideways ``curve`` · t² (m/s²); the ego-MLP reads only these ego-status fields."""
    def poses(t):
        xy = t[:, None] * v + 0.5 * t[:, None] ** 2 * a + np.outer(t ** 2, [0.0, curve])
        return np.column_stack([xy, np.zeros(len(t))])
    return SimpleNamespace(scene_name=scene, ego_velocity=np.asarray(v, float), ego_acceleration=np.asarray(a, float),
                           ego_yaw_rate=0.0, command=command, ego_history_poses=poses(T_HIST),
                           ego_history_mask=np.ones(4, bool), ego_future_poses=poses(T),
                           ego_future_mask=np.ones(6, bool))


def _l2_3s(model, samples) -> np.ndarray:
    pred = model.predict(samples)
    return np.linalg.norm(pred[:, 5] - np.stack([g.ego_future_poses[5, :2] for g in samples]), axis=1)


def test_features_are_documented_and_in_order():
    g = _sample("s", np.array([5.0, 0.2]), np.array([0.5, -0.1]), LEFT)
    x = ego_status_features(g)
    assert len(FEATURES) == len(x) == 24
    assert x[:5].tolist() == [5.0, 0.2, 0.5, -0.1, 0.0]
    np.testing.assert_allclose(x[5:8], [-2.0 * 5.0 + 2.0 * 0.5, -2.0 * 0.2 - 2.0 * 0.1, 0.0])   # pose at t-2 s
    assert x[17:21].tolist() == [1, 1, 1, 1] and x[21:].tolist() == [0, 1, 0]
    assert [n for n, _, _ in FEATURES][21:] == ["command right", "command left", "command straight"]


def test_normalisation_floors_continuous_keeps_binary_and_ignores_constants():
    x = np.zeros((4, 24))
    x[:, 0] = [0.0, 10.0, 0.0, 10.0]          # velocity x: std 5 m/s > floor 1
    x[:, 1] = [0.0, 0.01, 0.0, 0.01]          # velocity y: std 0.005 m/s, floored at 1 m/s
    x[:, 21] = [1, 0, 0, 0]                   # command right: 0/1, centred only
    x[:, 23] = [0, 1, 1, 1]                   # straight; left (22) never occurs
    mean, inv = normalisation(x)
    assert mean[0] == pytest.approx(5.0) and inv[0] == pytest.approx(1 / 5.0)
    assert inv[1] == pytest.approx(1.0)       # 1 / max(0.005, 1.0)
    assert inv[21] == inv[23] == 1.0 and mean[21] == pytest.approx(0.25)
    assert inv[22] == 0.0                     # never varies: ignored
    assert inv[2] == 0.0                      # acceleration x is constant here too


def test_a_command_never_seen_in_training_stays_near_constant_velocity():
    rng = np.random.default_rng(0)
    # Training: 6 scenes × 8 keyframes, straight (and a few right turns curving right), never "left".
    train = {}
    for s in range(6):
        for k in range(8):
            v = np.array([rng.uniform(2.0, 12.0), 0.0])
            a = np.array([rng.uniform(-1.0, 1.0), 0.0])
            turn = rng.random() < 0.15
            train[f"{s}-{k}"] = _sample(f"scene-{s}", v, a, RIGHT if turn else STRAIGHT, curve=-0.4 if turn else 0.0)
    # The largest deviation from constant velocity in training: |a| t²/2 ahead plus 0.4 t² sideways, at 3 s.
    largest = max(np.linalg.norm(g.ego_future_poses[5, :2] - 3.0 * g.ego_velocity) for g in train.values())
    assert largest <= np.hypot(0.5 * 9.0, 0.4 * 9.0)
    model = fit_ego_mlp(train, seed=0)
    val = [_sample("val", np.array([v, 0.0]), np.array([a, 0.0]), LEFT) for v, a in ((4.0, 0.5), (9.0, -0.8))]
    cv = np.stack([constant_velocity_path(g) for g in val])
    # The network alone (before the clip) already stays within the training deviation plus a metre: the
    # never-seen one-hot is ignored, not scaled by 1 / 1e-3 (the old ego-MLP put these plans 2.6 km away).
    raw = np.linalg.norm(model.raw(val)[:, 5] - cv[:, 5], axis=1)
    assert np.all(raw <= largest + 1.0), raw
    # The plan: at most the largest per-axis training correction away from constant velocity, at every step.
    dist = np.linalg.norm(model.predict(val) - cv, axis=-1)
    assert np.all(dist <= np.sqrt(2) * largest + 1e-9)
    # And the ego status is still used: it is closer to the truth than constant velocity on these two.
    assert np.all(_l2_3s(model, val) < np.linalg.norm(cv[:, 5] - [g.ego_future_poses[5, :2] for g in val], axis=1))


def test_learns_a_future_that_is_linear_in_the_inputs():
    rng = np.random.default_rng(1)

    def world(scenes: int, prefix: str) -> dict:
        out = {}
        for s in range(scenes):
            for k in range(10):
                out[f"{prefix}{s}-{k}"] = _sample(f"{prefix}{s}", rng.uniform([0.0, -1.0], [14.0, 1.0]),
                                                  rng.uniform([-1.5, -0.5], [1.5, 0.5]), STRAIGHT)
        return out

    train, val = world(20, "t"), list(world(3, "v").values())
    model = fit_ego_mlp(train, seed=0)
    l2 = _l2_3s(model, val)
    cv_l2 = np.array([np.linalg.norm(4.5 * g.ego_acceleration) for g in val])   # |a| t² / 2 at 3 s
    assert cv_l2.mean() > 2.0
    assert l2.mean() < 0.1 * cv_l2.mean() and l2.mean() < 0.3, (l2.mean(), cv_l2.mean())


def test_fit_needs_a_future():
    g = _sample("s", np.array([1.0, 0.0]), np.zeros(2), STRAIGHT)
    g.ego_future_mask = np.zeros(6, bool)
    with pytest.raises(ValueError, match="no training sample"):
        fit_ego_mlp({"a": g})


def test_cli_writes_the_ego_mlp_on_the_shards(tiny_shards, tmp_path):
    docs = {}
    for frame in ("ego", "lidar"):
        out = tmp_path / f"ego_mlp_{frame}.json"
        result = CliRunner().invoke(genad_eval, ["baseline", "ego-mlp", "--gt", str(tiny_shards), "--out", str(out),
                                                 "--frame", frame])
        assert result.exit_code == 0, result.output
        docs[frame] = json.loads(out.read_text())
        meta = docs[frame]["meta"]
        assert meta["method"] == "ego-mlp" and meta["frame"] == frame and "shards" in meta
        assert meta["uses_ego_status"] and meta["uses_gt_command"]
    val = load_ground_truth(tiny_shards, "val")
    assert set(docs["ego"]["results"]) == set(docs["lidar"]["results"]) == set(val)
    # The same plans as fitting here (fixed seed); the LiDAR-frame file holds them moved by the baselines' helper.
    model = fit_ego_mlp(load_ground_truth(tiny_shards, "train"), seed=0)
    tokens = sorted(val)
    for token, path in zip(tokens, model.predict([val[t] for t in tokens])):
        np.testing.assert_allclose(docs["ego"]["results"][token]["plan"], path, atol=1e-9)
        np.testing.assert_allclose(docs["lidar"]["results"][token]["plan"],
                                   baselines.path_in_frame(val[token], path, "lidar"), atol=1e-9)
    # The evaluator's own writer refuses it and says where it lives.
    with pytest.raises(ValueError, match="genad_model.ego_mlp"):
        baselines.write_baseline("ego-mlp", tiny_shards, tmp_path / "x.json")


def test_fits_on_the_train_split_of_other_shards_when_given(tiny_shards, tmp_path):
    # a held-out world has no train split of its own: the ego-MLP is fitted on the training world's shards
    same, explicit = tmp_path / "same.json", tmp_path / "explicit.json"
    write_ego_mlp(tiny_shards, same)
    write_ego_mlp(tiny_shards, explicit, train_shards_path=tiny_shards)
    assert json.loads(same.read_text())["results"] == json.loads(explicit.read_text())["results"]
    with pytest.raises(ShardError, match="elsewhere"):
        write_ego_mlp(tiny_shards, tmp_path / "x.json", train_shards_path=tmp_path / "elsewhere")
