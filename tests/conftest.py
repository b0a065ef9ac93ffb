"""Shared fixtures: the devkit runner, a tiny synthetic dataset in shards."""
from __future__ import annotations

import pytest

from tests.devkit_harness import run_devkit


@pytest.fixture(scope="session")
def devkit():
    """``devkit(code, **args) -> RESULT``: run a snippet under nuscenes-devkit 1.2.0 (see tests/devkit_harness.py)."""
    return run_devkit


@pytest.fixture(scope="session")
def tiny_shards(tmp_path_factory):
    """A tiny synthetic world converted to shards with images, built once per session: 4 scenes × 8 keyframes
    (``v1.0-trainval`` names: scene-0001, scene-0002, scene-0004 train; scene-0003 val), 6 cameras of 160×90 px,
    2 shard files of 2 scenes (one row group per scene). Returns the shards folder (``Shards.open`` it)."""
    from genad_data.convert.pipeline import ConvertConfig, convert
    from genad_data.synth.generate import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("tiny_world")
    synthesize(SynthConfig(out_dir=root / "nuscenes", version="v1.0-trainval", num_scenes=4, keyframes_per_scene=8,
                           image_width=160, image_height=90, seed=3), progress=False)
    convert(ConvertConfig(dataroot=root / "nuscenes", out_dir=root / "shards", version="v1.0-trainval",
                          scenes_per_shard=2), progress=False)
    return root / "shards"
