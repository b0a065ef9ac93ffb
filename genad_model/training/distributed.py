"""Several processes with ``torchrun``: the process group from the environment, and the few collectives the
loop needs. Without ``WORLD_SIZE`` in the environment everything runs as one process.

Losses all-reduce their normalisers inside ``forward`` (``genad_model.losses.reduction.average_factor``), so every
process must run the same loss code at every step: the loop never skips a step on one process, agrees on a stop
(non-finite loss) with :func:`any_flag`, and validates on rank 0 only, without targets (no collectives).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


class DeviceUnavailable(ValueError):
    """``--device cuda`` where this process cannot use CUDA."""


def require_device(device: str) -> None:
    """Refuse a device this process cannot use, saying why (a CPU-only PyTorch build, or no visible GPU)."""
    if device == "cpu":
        return
    if device != "cuda":
        raise DeviceUnavailable(f"--device {device!r}: choose 'cpu' or 'cuda'")
    if torch.version.cuda is None:
        raise DeviceUnavailable(f"--device cuda: this PyTorch ({torch.__version__}) is built without CUDA "
                                f"(use --device cpu, or install a CUDA build of torch)")
    if not torch.cuda.is_available():
        raise DeviceUnavailable("--device cuda: no CUDA device is visible to this process (check "
                                "CUDA_VISIBLE_DEVICES and the driver, or use --device cpu)")


@dataclass(frozen=True)
class Processes:
    """This process's place among ``world_size`` processes and its device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def start(device: str) -> Processes:
    """Join the process group that torchrun describes (gloo on CPU, nccl on CUDA), or run as one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    require_device(device)
    if device == "cuda":
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return Processes(rank=rank, world_size=world, local_rank=local, device=dev)


def stop() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def any_flag(flag: bool, processes: Processes) -> bool:
    """True when ``flag`` is True on any process (a collective: every process must call it)."""
    if not processes.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=processes.device)
    dist.all_reduce(t)
    return bool(t.item() > 0)


def any_flags(flags: list[bool], processes: Processes) -> list[bool]:
    """Element-wise :func:`any_flag` of several flags in one collective."""
    if not processes.distributed:
        return list(flags)
    t = torch.tensor([1.0 if f else 0.0 for f in flags], device=processes.device)
    dist.all_reduce(t)
    return [bool(v > 0) for v in t.tolist()]


def barrier(processes: Processes) -> None:
    if processes.distributed:
        dist.barrier()


def gather(obj, processes: Processes) -> list:
    """Every process's ``obj``, in rank order (on every process)."""
    if not processes.distributed:
        return [obj]
    out: list = [None] * processes.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast(obj, processes: Processes):
    """Rank 0's ``obj`` on every process."""
    if not processes.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]
