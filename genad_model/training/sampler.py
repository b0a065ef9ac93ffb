"""Which keyframes each process trains on at each step: a scene-chunked shuffle that is a pure function of
(seed, epoch), cut into global batches, each split evenly over the processes.

A Parquet row group is a whole scene, so reading keyframes in random order would decompress a scene's images
for every keyframe. The epoch order therefore shuffles the scenes, cuts them into chunks of ``chunk_scenes``
scenes and shuffles the keyframes inside each chunk: consecutive batches come from a few scenes, which the
dataset's row-group cache holds. The order is padded (wrapping round) to a whole number of global batches.

Global batch ``s`` is positions ``[s·G, (s+1)·G)`` of the epoch order; process ``r`` of ``W`` takes the
``r``-th contiguous slice of ``G / W``. One process with batch G therefore sees exactly the samples that W
processes see together, and resuming at step ``s`` needs nothing but ``s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np


@dataclass(frozen=True)
class EpochPlan:
    """The batches of a training run over ``scene_of`` (N,) scene ids of the training keyframes."""

    scene_of: tuple[int, ...]
    global_batch: int
    seed: int = 0
    chunk_scenes: int = 8
    rank: int = 0
    world_size: int = 1

    def __post_init__(self) -> None:
        if not self.scene_of:
            raise ValueError("no training keyframes")
        if self.global_batch < 1 or self.global_batch % self.world_size:
            raise ValueError(f"the global batch size {self.global_batch} must be a positive multiple of the "
                             f"number of processes {self.world_size}")

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(len(self.scene_of) / self.global_batch)

    @property
    def local_batch(self) -> int:
        return self.global_batch // self.world_size

    def order(self, epoch: int) -> np.ndarray:
        """The epoch's keyframe indices (steps_per_epoch · global_batch,) in training order."""
        rng = np.random.default_rng((self.seed, epoch, 0x5CE7E))
        scene_of = np.asarray(self.scene_of)
        scenes = rng.permutation(np.unique(scene_of))
        members = {s: np.flatnonzero(scene_of == s) for s in scenes}
        parts = []
        for start in range(0, len(scenes), self.chunk_scenes):
            chunk = np.concatenate([members[s] for s in scenes[start:start + self.chunk_scenes]])
            parts.append(rng.permutation(chunk))
        order = np.concatenate(parts)
        total = self.steps_per_epoch * self.global_batch
        return np.resize(order, total)          # wraps round to fill the last batch

    def batch_keys(self, step: int) -> list[tuple[int, int]]:
        """(keyframe index, epoch) of this process's share of global batch ``step`` (0-based, over all epochs)."""
        epoch, within = divmod(step, self.steps_per_epoch)
        order = self.order(epoch)
        start = within * self.global_batch + self.rank * self.local_batch
        return [(int(i), epoch) for i in order[start:start + self.local_batch]]


class StepBatches:
    """A batch sampler for ``DataLoader(batch_sampler=...)``: this process's keys for steps [start, stop)."""

    def __init__(self, plan: EpochPlan, start: int, stop: int) -> None:
        self.plan, self.start, self.stop = plan, start, stop

    def __len__(self) -> int:
        return max(self.stop - self.start, 0)

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        cached_epoch, order = None, None
        for step in range(self.start, self.stop):
            epoch, within = divmod(step, self.plan.steps_per_epoch)
            if epoch != cached_epoch:
                cached_epoch, order = epoch, self.plan.order(epoch)
            begin = within * self.plan.global_batch + self.plan.rank * self.plan.local_batch
            yield [(int(i), epoch) for i in order[begin:begin + self.plan.local_batch]]
