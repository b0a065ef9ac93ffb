"""``genad-model benchmark``: how fast a preset trains and predicts on this machine, and what the data loader
delivers.

Measured in one run: training samples/s (forward, backward and optimiser step on the preset's global batch),
recurrent inference samples/s (one frame with the cached BEV, prior mean, as ``predict``), data-loader samples/s
alone (from real shards with ``--shards``), peak memory, and the achieved FLOP/s of a training step (FLOPs
counted by ``torch.utils.flop_counter``) next to the matrix-multiply peak measured with the same dtype on the same
device. On a GPU the times come from CUDA events.
"""
from __future__ import annotations

import dataclasses
import platform
import resource
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from genad_model.config import preset
from genad_model.model import GenAD
from genad_model.synthetic_batch import synthetic_batch
from genad_model.training.config import check_at_least, train_preset
from genad_model.training.schedule import build_optimizer


@dataclass(frozen=True)
class BenchmarkSettings:
    preset: str = "tiny"
    shards: Path | None = None
    device: str = "cpu"
    batch_size: int | None = None
    steps: int = 10
    warmup: int = 2
    amp: str = "off"
    threads: int = 1
    workers: int = 2

    def __post_init__(self) -> None:
        check_at_least(self, "benchmark ", {"steps": 1, "warmup": 0, "threads": 1, "workers": 0, "batch_size": 1},
                       optional=("batch_size",))
        if self.amp not in ("off", "bf16"):
            raise ValueError(f"benchmark amp must be 'off' or 'bf16', got {self.amp!r}")


class _Timer:
    """Wall time on the CPU, CUDA events on a GPU (seconds)."""

    def __init__(self, device: torch.device) -> None:
        self.cuda = device.type == "cuda"

    def __enter__(self):
        if self.cuda:
            self.start, self.end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            self.start.record()
        else:
            self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.cuda:
            self.end.record()
            torch.cuda.synchronize()
            self.seconds = self.start.elapsed_time(self.end) / 1000.0
        else:
            self.seconds = time.perf_counter() - self.t0


def matmul_peak_flops(device: torch.device, dtype: torch.dtype, n: int | None = None, repeats: int = 10) -> float:
    """Achieved FLOP/s of an n × n matrix product (2n³ FLOPs) — the practical peak of this device and dtype."""
    n = n or (8192 if device.type == "cuda" else 1024)
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    for _ in range(2):
        a @ b
    with _Timer(device) as t:
        for _ in range(repeats):
            a @ b
    return 2.0 * n ** 3 * repeats / t.seconds


def _count_flops(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops()


def training_step_flops(model: GenAD, batch, autocast) -> float:
    """FLOPs of one training step, counted on the forward passes: the whole forward (history frames included)
    plus twice the current frame's forward (the backward of a layer costs about twice its forward; history
    frames run without gradients). Counted under ``no_grad`` (the counter's module hooks need it)."""
    single = dataclasses.replace(batch, images=batch.images[:, -1:], ego2img=batch.ego2img[:, -1:],
                                 ego_motion=batch.ego_motion[:, -1:], prev_valid=batch.prev_valid[:, -1:],
                                 ego_state=None if batch.ego_state is None else batch.ego_state[:, -1:])
    flags = [p.requires_grad for p in model.parameters()]
    for p in model.parameters():          # the counter's module tracker cannot hook leaf tensors that need grad
        p.requires_grad_(False)
    try:
        with torch.no_grad(), autocast:
            whole = _count_flops(lambda: model(batch))
            current = _count_flops(lambda: model(single))
    finally:
        for p, flag in zip(model.parameters(), flags):
            p.requires_grad_(flag)
    return float(whole + 2 * current)


def _batch(cfg, batch_size: int, device, with_targets: bool = True, seed: int = 0):
    return synthetic_batch(cfg, batch_size=batch_size, seed=seed, with_targets=with_targets).to(device)


def run_benchmark(settings: BenchmarkSettings) -> dict:
    """Every measurement as a dict (see the module docstring)."""
    from genad_model.training.distributed import require_device

    require_device(settings.device)
    torch.set_num_threads(settings.threads)
    device = torch.device(settings.device)
    cfg = preset(settings.preset)
    dataset = None if settings.shards is None else _train_dataset(settings.shards, cfg)   # refused before timing
    tcfg = train_preset(settings.preset)
    batch_size = settings.batch_size or tcfg.batch_size
    amp_dtype = torch.bfloat16 if settings.amp == "bf16" else torch.float32
    autocast = torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=settings.amp == "bf16")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    torch.manual_seed(0)
    model = GenAD(cfg).to(device).train()
    optimizer, scheduler = build_optimizer(model, tcfg, 1000, 60)
    batch = _batch(cfg, batch_size, device)

    def train_step():
        with autocast:
            out = model(batch)
        out.loss.backward()
        torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], tcfg.grad_clip)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad(set_to_none=True)

    for _ in range(settings.warmup):
        train_step()
    with _Timer(device) as t:
        for _ in range(settings.steps):
            train_step()
    train_s = t.seconds / settings.steps

    step_flops = training_step_flops(model, batch, autocast)

    # recurrent inference: one frame per sample with the previous BEV cached
    model.eval()
    single = _batch(cfg.replace(history_frames=0), batch_size, device, with_targets=False)
    single = dataclasses.replace(single, prev_valid=torch.ones_like(single.prev_valid))
    with torch.no_grad(), autocast:
        prev = model(dataclasses.replace(single, prev_valid=torch.zeros_like(single.prev_valid))).bev
        for _ in range(settings.warmup):
            prev = model(single, prev_bev=prev).bev
        with _Timer(device) as t:
            for _ in range(settings.steps):
                prev = model(single, prev_bev=prev).bev
    infer_s = t.seconds / settings.steps

    peak = matmul_peak_flops(device, amp_dtype if device.type == "cuda" else torch.float32)
    report = {
        "preset": settings.preset, "device": _device_name(device), "threads": settings.threads, "amp": settings.amp,
        "batch_size": batch_size, "frames": cfg.history_frames + 1,
        "train_samples_per_s": batch_size / train_s, "train_step_s": train_s,
        "inference_samples_per_s": batch_size / infer_s,
        "train_step_tflop_estimate": step_flops / 1e12, "achieved_tflops": step_flops / train_s / 1e12,
        "matmul_peak_tflops": peak / 1e12, "fraction_of_peak": step_flops / train_s / peak,
    }
    if device.type == "cuda":
        report["peak_memory_gib"] = torch.cuda.max_memory_allocated() / 2 ** 30
    else:
        report["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    if settings.shards is not None:
        report.update(loader_throughput(dataset, batch_size, settings.workers, settings.steps))
        report["loader_over_training"] = report["loader_samples_per_s"] / report["train_samples_per_s"]
    return report


def _train_dataset(shards: Path, cfg):
    """The training dataset over the 'train' split of ``shards``; ValueError when there is none to read."""
    from genad_model.training.data import DataConfig, ShardDataset

    dataset = ShardDataset(shards, "train", DataConfig.from_model(cfg, train=True), seed=0)
    if len(dataset) == 0:
        raise ValueError(f"{shards}: the 'train' split has no keyframes to measure the data loader on")
    return dataset


def loader_throughput(dataset, batch_size: int, workers: int, steps: int) -> dict:
    """Samples/s of the training data loader alone (decode, augmentation, targets, collate) over ``dataset``
    (a ``ShardDataset`` of real shards)."""
    from genad_model.training.data import collate, worker_init
    from genad_model.training.sampler import EpochPlan, StepBatches

    plan = EpochPlan(tuple(int(s) for s in dataset.index.scene_of), batch_size)
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=StepBatches(plan, 0, steps + 2), num_workers=workers,
                                         collate_fn=collate, worker_init_fn=worker_init,
                                         prefetch_factor=4 if workers else None)
    it = iter(loader)
    next(it)
    next(it)                                   # workers started, first row groups read
    t0 = time.perf_counter()
    n = 0
    for b in it:
        n += len(b.sample_tokens)
    seconds = time.perf_counter() - t0
    return {"loader_samples_per_s": n / seconds, "loader_workers": workers}


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{platform.processor() or platform.machine()} CPU"


def format_benchmark(report: dict) -> str:
    lines = [f"GenAD-{report['preset']} on {report['device']} (threads {report['threads']}, amp {report['amp']}, "
             f"batch {report['batch_size']}, {report['frames']} frames)"]
    lines.append(f"  training            {report['train_samples_per_s']:8.2f} samples/s  ({report['train_step_s']:.3f} s/step)")
    lines.append(f"  inference (recurr.) {report['inference_samples_per_s']:8.2f} samples/s")
    if "loader_samples_per_s" in report:
        lines.append(f"  data loader alone   {report['loader_samples_per_s']:8.2f} samples/s  "
                     f"({report['loader_workers']} workers; {report['loader_over_training']:.1f}× training)")
    mem = report.get("peak_memory_gib", report.get("peak_rss_gib"))
    lines.append(f"  peak memory         {mem:8.2f} GiB")
    lines.append(f"  achieved            {report['achieved_tflops']:8.3f} TFLOP/s of a measured matmul peak "
                 f"{report['matmul_peak_tflops']:.3f} TFLOP/s ({100 * report['fraction_of_peak']:.1f} %)")
    return "\n".join(lines)
