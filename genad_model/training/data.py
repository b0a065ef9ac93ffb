"""The shard loader's public API in one import (the pieces live in one module per job).

    data = DataConfig.from_model(cfg, train=True)
    dataset = ShardDataset("shards/", "train", data, seed=0)
    loader = DataLoader(dataset, batch_sampler=..., collate_fn=collate, worker_init_fn=worker_init, num_workers=2)
    for loader_batch in loader:                     # keys are (index, epoch)
        batch = loader_batch.to_batch("cuda", gridmask=GridMask())

``data_config`` (DataConfig), ``shard_index`` (ShardIndex: where each keyframe lies, its earlier keyframes),
``history`` (the frame window, ego motion, prev_valid), ``images`` (decode, photometric distortion, resize, pad,
``ego2img``), ``targets`` (box filter, agent futures, map cut and resample, ego future), ``dataset``
(ShardDataset, worker_init, sample_key), ``gridmask`` (GridMask), ``collate`` (LoaderBatch, collate, to_batch).
"""
from genad_model.training.collate import LoaderBatch, collate
from genad_model.training.data_config import DataConfig
from genad_model.training.dataset import ShardDataset, sample_key, worker_init
from genad_model.training.gridmask import GridMask
from genad_model.training.images import IMAGE_MEAN_RGB, IMAGE_STD_RGB
from genad_model.training.shard_index import ShardIndex
from genad_model.training.targets import KeyframeTargets, keyframe_targets

__all__ = ["DataConfig", "GridMask", "IMAGE_MEAN_RGB", "IMAGE_STD_RGB", "KeyframeTargets", "LoaderBatch",
           "ShardDataset", "ShardIndex", "collate", "keyframe_targets", "sample_key", "worker_init"]
