"""The shard dataset on the session's tiny synthetic shards: index, history windows, images, determinism,
pickling, collate → Batch, and one GenAD forward with targets."""
from __future__ import annotations

import json
import pickle
import shutil

import cv2
import numpy as np
import pytest
import torch

from genad_data.shards.reader import ShardError, Shards
from genad_model.config import preset
from genad_model.model import GenAD
from genad_model.training.data import (
    IMAGE_MEAN_RGB,
    IMAGE_STD_RGB,
    DataConfig,
    GridMask,
    ShardDataset,
    ShardIndex,
    collate,
    sample_key,
    worker_init,
)
from genad_model.training.history import relative_motion
from genad_model.training.targets import ego_state

TINY = preset("tiny")
EVAL = DataConfig.from_model(TINY, train=False)
TRAIN = DataConfig.from_model(TINY, train=True)


@pytest.fixture(scope="module")
def rows(tiny_shards):
    """Every train keyframe's poses, ego state and first camera image, by token."""
    cols = ["sample_token", "ego2global", "ego_velocity_mps", "ego_acceleration_mps2", "ego_yaw_rate_radps",
            "cam_jpeg", "index_in_scene", "scene_token"]
    return {kf.sample_token: kf.as_dict() for kf in Shards.open(tiny_shards).records(columns=cols, split="train")}


def test_the_index_lists_the_split_in_shard_order(tiny_shards):
    index = ShardIndex.build(tiny_shards, "train")
    assert len(index) == 24 and len(ShardIndex.build(tiny_shards, "val")) == 8
    assert index.scene_of.tolist() == [0] * 8 + [1] * 8 + [2] * 8
    # the val scene (scene-0003) sits in the second file between train scenes: row group 1 of file 1 is scene-0004
    assert index.location[0].tolist() == [0, 0, 0] and index.location[8].tolist() == [0, 1, 0]
    assert index.location[16].tolist() == [1, 1, 0] and index.location[23].tolist() == [1, 1, 7]
    assert index.previous(3) == [2, 1, 0] and index.previous(3, 2) == [2, 1]
    assert index.previous(8) == [] and index.previous(9) == [8]
    assert index.index_in_scene[:8].tolist() == list(range(8))


def test_an_eval_item_at_the_scene_start(tiny_shards, rows):
    ds = ShardDataset(tiny_shards, "train", EVAL)
    first, third = ds[8], ds[10]                   # keyframes 0 and 2 of the second scene
    f = EVAL.frames
    assert first["images"].shape == (f, 6, 96, 160, 3) and first["images"].dtype == np.uint8
    assert first["prev_valid"].tolist() == [False, False, False]
    np.testing.assert_array_equal(first["ego_motion"], 0)
    assert all(np.array_equal(first["images"][k], first["images"][-1]) for k in range(f))   # current images reused
    assert third["prev_valid"].tolist() == [False, True, True]
    tokens = [ds.index.tokens[i] for i in (8, 9, 10)]
    for k in (1, 2):
        expected = relative_motion(rows[tokens[k - 1]]["ego2global"], rows[tokens[k]]["ego2global"])
        np.testing.assert_allclose(third["ego_motion"][k], expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(third["ego_state"][k], ego_state(rows[tokens[k]]), rtol=1e-6)
    # eval: no photometric distortion, the stored image as is (160×90, no resize), RGB, padded to 96 rows
    jpeg = rows[tokens[2]]["cam_jpeg"][0]
    plain = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(third["images"][2, 0, :90], plain)
    assert (third["images"][2, :, 90:] == 0).all() and third["image_hw"][2].tolist() == [[90, 160]] * 6
    assert third["sample_token"] == tokens[2] and third["sample_key"] == sample_key(0, 0, 10)


def test_duplicate_padding_at_the_scene_start(tiny_shards):
    first = ShardDataset(tiny_shards, "train", DataConfig.from_model(TINY, train=False, history_pad="duplicate"))[8]
    assert first["prev_valid"].tolist() == [False, True, True]
    np.testing.assert_allclose(first["ego_motion"], 0, atol=1e-9)


def test_training_items_are_a_function_of_seed_epoch_and_index(tiny_shards):
    ds = ShardDataset(tiny_shards, "train", TRAIN, seed=4)
    a, b = ds[(13, 2)], ds[(13, 2)]
    for name in ("images", "ego2img", "ego_motion", "prev_valid", "ego_state", "boxes", "map_points"):
        np.testing.assert_array_equal(a[name], b[name])
    # photometric distortion: the current frame differs from the plain decode that eval returns
    plain = ShardDataset(tiny_shards, "train", EVAL)[13]
    assert not np.array_equal(a["images"][-1], plain["images"][-1])
    np.testing.assert_array_equal(a["boxes"], plain["boxes"])                   # the targets are not augmented
    # a fresh process (pickled dataset) gives the same item; other epochs draw other histories and distortions
    clone = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(clone[(13, 2)]["images"], a["images"])
    histories = {tuple(np.round(ds[(13, e)]["ego_motion"][:, 0], 4)) for e in range(8)}
    assert len(histories) > 1
    assert not np.array_equal(ds[(13, 3)]["images"][-1], a["images"][-1])
    assert ds[(13, 2)]["sample_key"] != ds[(13, 3)]["sample_key"]
    # without photometric distortion training only changes the history choice
    quiet = ShardDataset(tiny_shards, "train", DataConfig.from_model(TINY, train=True, photometric=False), seed=4)
    np.testing.assert_array_equal(quiet[(13, 2)]["images"][-1], plain["images"][-1])


def test_the_row_group_cache_is_bounded(tiny_shards):
    ds = ShardDataset(tiny_shards, "train", EVAL, cache_row_groups=2)
    for i in (0, 8, 16, 0):
        ds[i]
    assert list(ds._cache) == [(1, 1), (0, 0)]


def test_shards_without_images_are_refused(tiny_shards, tmp_path):
    copy = tmp_path / "shards"
    shutil.copytree(tiny_shards, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["settings"]["include_images"] = False
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match="shards without images: convert without --no-images"):
        ShardDataset(copy, "train", EVAL)


def test_collate_to_batch_and_a_forward_pass_with_targets(tiny_shards):
    torch.manual_seed(0)
    ds = ShardDataset(tiny_shards, "train", TRAIN, seed=1)
    loader_batch = collate([ds[(9, 0)], ds[(20, 0)]])
    assert loader_batch.images.shape == (2, 3, 6, 96, 160, 3) and loader_batch.ego_state.shape == (2, 3, 5)
    assert loader_batch.sample_keys.tolist() == [sample_key(1, 0, 9), sample_key(1, 0, 20)]
    plain = loader_batch.to_batch("cpu")
    # normalised RGB: (x − mean) / std inside the image, 0 in the padding
    x = loader_batch.images[0, -1, 0, 10, 20].float()
    expected = (x - torch.tensor(IMAGE_MEAN_RGB)) / torch.tensor(IMAGE_STD_RGB)
    torch.testing.assert_close(plain.images[0, -1, 0, :, 10, 20], expected)
    assert (plain.images[:, :, :, :, 90:] == 0).all()
    assert torch.equal(plain.sample_seeds, loader_batch.sample_keys)
    # GridMask on the current frame only
    masked = loader_batch.to_batch("cpu", gridmask=GridMask(p=1.0))
    assert torch.equal(masked.images[:, :-1], plain.images[:, :-1])
    changed = (masked.images[:, -1] != plain.images[:, -1]).float().mean().item()
    assert 0.1 < changed < 0.45
    model = GenAD(TINY).train()
    out = model(loader_batch.to_batch("cpu", gridmask=GridMask()))
    assert out.losses and torch.isfinite(out.loss)


def test_a_worker_process_loads_the_same_batch(tiny_shards):
    ds = ShardDataset(tiny_shards, "train", TRAIN, seed=2)
    keys = [(13, 2), (5, 1)]
    loader = torch.utils.data.DataLoader(ds, batch_sampler=[keys], collate_fn=collate, num_workers=1,
                                         worker_init_fn=worker_init)
    (from_worker,) = list(loader)
    here = collate([ds[k] for k in keys])
    assert torch.equal(from_worker.images, here.images) and from_worker.sample_tokens == here.sample_tokens
    assert torch.equal(from_worker.sample_keys, here.sample_keys)
    assert all(torch.equal(a, b) for a, b in zip(from_worker.targets.map_points, here.targets.map_points))
