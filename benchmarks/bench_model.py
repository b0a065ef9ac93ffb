"""Benchmark the GenAD network: parameters, inference and training-step time, peak memory, per preset.

    python benchmarks/bench_model.py --preset tiny                      # CPU, batch 1, 3-frame queue
    python benchmarks/bench_model.py --preset official --steps 2        # paper scale on CPU (slow)
    python benchmarks/bench_model.py --preset paper --device cuda --batch 2

Inputs are synthetic batches (``genad_model.synthetic_batch``) with the preset's real shapes; a training
step is forward + every loss + backward + AdamW. The first step of each kind is a warm-up and not timed.
"""
from __future__ import annotations

import argparse
import resource
import time

import torch

from genad_model.config import preset
from genad_model.model import GenAD
from genad_model.summary import parameter_table
from genad_model.synthetic_batch import synthetic_batch


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, steps: int, device: torch.device) -> float:
    fn()                                  # warm-up
    _sync(device)
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    _sync(device)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="tiny", choices=["tiny", "official", "paper"])
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--steps", type=int, default=10, help="timed steps of each kind")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    torch.manual_seed(0)
    config = preset(args.preset)
    model = GenAD(config).to(device)
    for name, total, trainable in parameter_table(model):
        print(f"{name:<14} {total / 1e6:8.3f} M parameters ({trainable / 1e6:.3f} M trainable)")
    batch = synthetic_batch(config, batch_size=args.batch, seed=0).to(device)
    print(f"input: {config.history_frames + 1} frames × 6 cameras × {config.geometry.image_hw} px, batch {args.batch},"
          f" device {device}, {torch.get_num_threads()} CPU threads")

    model.eval()

    def infer() -> None:
        with torch.no_grad():
            model(batch)

    infer_s = _timed(infer, args.steps, device)
    model.train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-4, weight_decay=0.01)

    def train_step() -> None:
        loss = model(batch).loss
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        optimiser.step()

    train_s = _timed(train_step, args.steps, device)
    print(f"inference     {infer_s:8.3f} s/batch   {args.batch / infer_s:8.2f} samples/s")
    print(f"training step {train_s:8.3f} s/batch   {args.batch / train_s:8.2f} samples/s")
    print(f"peak RSS      {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:8.0f} MiB")
    if device.type == "cuda":
        print(f"peak GPU mem  {torch.cuda.max_memory_allocated(device) / 2**30:8.2f} GiB")


if __name__ == "__main__":
    main()
