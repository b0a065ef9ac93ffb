"""Two CPU processes under torchrun (DDP, gloo) train the same model as one process with the same global batch.

It holds by construction: each process takes a contiguous slice of every global batch, every sample's
randomness is keyed by the sample, and every loss normaliser is a global count. Batch norm must be frozen and
dropout off, because those are per-process by nature (docs/training.md).

The optimiser runs with Adam's eps at 1e-3 instead of 1e-8. The processes sum the same gradients in another
order, so they agree to float rounding (~1e-7 relative); Adam divides each gradient element by its own
magnitude plus eps, and for elements near 1e-8 (there are always some) that turns rounding into parameter
differences up to 2·lr. With eps 1e-3 the update is a smooth function of the gradient, and the parameters
after a few steps show what DDP is responsible for: whether the gradients are those of one process.
Tolerance: the processes also run the network on batches of another size (1 and 2), whose batched kernels round
differently, and the Hungarian matchings of near-tied boxes can then differ; over 3 steps that leaves
parameter differences of a few 1e-6 (measured: ≤ 6e-6). A DDP error is much larger: gradients of half the
batch, or summed instead of averaged, move the parameters by ~lr = 1e-3 per step."""
from __future__ import annotations

import csv
import os
import socket
import subprocess
import sys
from pathlib import Path

import torch

from genad_model.training.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[3]
SETTINGS = ["--set", "backbone.frozen_batchnorm=true", "--set", "bev.dropout=0", "--set", "detection.dropout=0",
            "--set", "map.dropout=0", "--set", "interaction.dropout=0"]
COMMON = ["--steps", "3", "--batch-size", "2", "--workers", "0", "--threads", "1", "--no-progress",
          "--set", "train.adam_eps=1e-3", *SETTINGS]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(args: list[str], cwd: Path = REPO) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


def test_two_processes_equal_one_process_with_the_same_global_batch(tiny_shards, tmp_path):
    cli = str(REPO / "cli" / "model.py")
    # without --out: rank 0 names the new runs/<preset>-<date>-<time>/ for both processes
    (tmp_path / "work").mkdir()
    done = _run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                 str(_free_port()), cli, "train", str(tiny_shards), *COMMON], cwd=tmp_path / "work")
    folders = list((tmp_path / "work" / "runs").iterdir())
    assert len(folders) == 1 and folders[0].name.startswith("tiny-"), folders
    assert done.stderr.count("run folder: ") == 1 and done.stdout.count("done at step 3 of 3") == 1
    _run([sys.executable, cli, "train", str(tiny_shards), "--out", str(tmp_path / "one"), *COMMON])
    ddp_dir = folders[0]
    ddp = load_checkpoint(ddp_dir / "last.pt")
    one = load_checkpoint(tmp_path / "one" / "last.pt")
    assert ddp["world_size"] == 2 and one["world_size"] == 1 and ddp["step"] == one["step"] == 3
    for name, value in one["model"].items():
        other = ddp["model"][name]
        assert torch.allclose(value, other, rtol=1e-5, atol=2e-5), (name, (value - other).abs().max())
    # losses logged by rank 0 are the means over both processes, i.e. the one-process losses
    rows_ddp = list(csv.DictReader((ddp_dir / "train.csv").open()))
    rows_one = list(csv.DictReader((tmp_path / "one" / "train.csv").open()))
    for a, b in zip(rows_ddp, rows_one):
        assert abs(float(a["loss"]) - float(b["loss"])) <= 1e-4 * abs(float(b["loss"])), (a["loss"], b["loss"])
