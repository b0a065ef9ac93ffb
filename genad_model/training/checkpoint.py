"""Checkpoints that carry their configuration and everything a bit-exact resume needs.

A checkpoint is a dict that ``torch.load(path, weights_only=True)`` reads: ``model`` (state dict, unwrapped from
DDP), ``optimizer``, ``scheduler``, ``config`` (``GenADConfig.to_dict()``), ``train`` (``TrainConfig.to_dict()``),
``step`` (optimiser steps done), ``epoch``, ``shards`` (schema version and manifest hash), and ``rng``: the
torch (CPU and CUDA), numpy and Python generator states of every process, in rank order. The sampler needs
only ``step`` (its order is a function of the seed and the epoch). Written atomically (temporary name, rename).
"""
from __future__ import annotations

import io
import random
import zipfile
from pathlib import Path

import numpy as np
import torch

from genad_data.atomic_io import write_bytes

FORMAT = "genad.checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A file that is not a genad checkpoint of this version."""


def rng_state() -> dict:
    """This process's generator states, in types ``weights_only`` loading accepts."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                       "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
             "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]}}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, content: dict) -> None:
    """Write ``content`` (see the module docstring) atomically."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "version": VERSION, **content}, buffer)
    write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path | str, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint with ``weights_only=True``; a clear error for anything else."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"{path}: not a checkpoint (not a complete zip archive, which torch.save writes: "
                              f"another kind of file, or one cut short)")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:   # truncated, not a torch file, pickled objects
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a genad checkpoint (no format {FORMAT!r})")
    if data.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {data.get('version')}, this genad reads {VERSION}")
    for key in ("model", "config", "step"):
        if key not in data:
            raise CheckpointError(f"{path}: checkpoint without {key!r}")
    return data
