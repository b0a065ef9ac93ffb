"""``genad-model train``: one training loop over the shards, read top to bottom.

    spec = RunSpec(shards=Path("shards"), out=Path("runs/tiny"), model=preset("tiny"), train=tiny_train())
    train(spec)

One process, or several under ``torchrun`` (DDP; gloo on CPU, nccl on CUDA). Every process builds the same
plan of batches (``genad_model.training.sampler``) and takes its slice of each global batch; every random choice
of a sample (history frames, photometric distortion, GridMask, the VAE's ε) is keyed by the sample's index and
epoch, and every loss normaliser is a global count, so N processes train the same model as one process with
the same global batch (with dropout 0 and frozen or synchronised batch norm; dropout masks are drawn per process).

The run folder holds ``config.json`` (model and training settings, shards, schema version), ``train.csv`` (one
row per step: every loss term, both learning rates, gradient norm, samples/s, the fraction of time spent waiting
for data, validation metrics where validated), ``last.pt`` and ``checkpoints/step-N.pt``, and ``val/step-N/``
(predictions and metrics). Only rank 0 writes.
"""
from __future__ import annotations

import csv
import dataclasses
import datetime
import io
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel

from genad_data.atomic_io import write_bytes, write_json
from genad_data.shards.reader import Shards
from genad_data.shards.schema import SCHEMA_VERSION
from genad_eval.prediction_writer import shards_meta
from genad_model.config import GenADConfig, not_genad_settings
from genad_model.model import GenAD, count_parameters
from genad_model.training import distributed
from genad_model.training.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from genad_model.training.config import TrainConfig
from genad_model.training.data import DataConfig, GridMask, ShardDataset, collate, worker_init
from genad_model.training.sampler import EpochPlan, StepBatches
from genad_model.training.schedule import build_optimizer

RUN_FORMAT = "genad.run"
#: Validation columns of train.csv (genad protocol): planning L2 and collision at 3 s, EPA (car), map and
#: detection mAP.
VAL_COLUMNS = ("val_l2_3s", "val_collision_3s", "val_epa", "val_map_mAP", "val_det_mAP")


class TrainingError(RuntimeError):
    """A run that cannot start or go on (bad input, non-finite loss); the message says why."""


@dataclass(frozen=True)
class RunSpec:
    """What to train, on what, into which folder. ``out`` None: a new ``runs/<preset>-<date>-<time>/``, named
    by rank 0 for every process. ``resume`` continues from ``out/last.pt``; ``stop_after`` stops (with a
    checkpoint) once that many steps are done, as a scheduler's time limit would."""

    shards: Path
    out: Path | None
    model: GenADConfig
    train: TrainConfig
    resume: bool = False
    stop_after: int | None = None
    progress: bool = True


@dataclass
class RunResult:
    step: int
    total_steps: int
    start_step: int = 0          # where this call began: 0, or the resumed checkpoint's step
    last_losses: dict = field(default_factory=dict)
    validations: list = field(default_factory=list)
    stopped_early: bool = False
    out: Path | None = None      # the run folder


def default_run_dir(preset_name: str, root: Path = Path("runs")) -> Path:
    """``runs/<preset>-<YYYYmmdd>-<HHMMSS>/`` (a suffix is added if it exists)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = root / f"{preset_name}-{stamp}"
    n = 1
    while path.exists():
        n += 1
        path = root / f"{preset_name}-{stamp}-{n}"
    return path


def read_run_config(run_dir: Path) -> tuple[GenADConfig, TrainConfig, dict]:
    """The model and training settings stored in ``run_dir/config.json``."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise TrainingError(f"{path}: no run configuration (is {run_dir} a genad-model train folder?)")
    try:
        doc = json.loads(path.read_text())
        return GenADConfig.from_dict(doc["model"]), TrainConfig.from_dict(doc["train"]), doc
    except (ValueError, KeyError, TypeError) as exc:
        raise TrainingError(f"{path}: not a valid run configuration ({exc})") from None


def train(spec: RunSpec) -> RunResult:
    """Train as ``spec`` says; returns where it stopped. Raises TrainingError with a one-line reason."""
    cfg, tcfg = spec.model, spec.train
    procs = distributed.start(tcfg.device)
    try:
        if spec.out is None:
            if spec.resume:
                raise TrainingError("resume needs the run folder to continue (--out RUN)")
            # one name for every process: each would otherwise read its own clock
            spec = dataclasses.replace(spec, out=distributed.broadcast(default_run_dir(cfg.name), procs))
        if procs.is_main:
            print(f"run folder: {spec.out}", file=sys.stderr, flush=True)
        return _train(spec, cfg, tcfg, procs)
    finally:
        distributed.stop()


def _train(spec: RunSpec, cfg: GenADConfig, tcfg: TrainConfig, procs: distributed.Processes) -> RunResult:
    torch.set_num_threads(tcfg.threads)
    out = Path(spec.out)
    # ---------------------------------------------------------------- data
    try:
        shards = Shards.open(spec.shards)
    except ValueError as exc:
        raise TrainingError(str(exc)) from None
    check_fits(cfg, spec.shards)
    data_cfg = DataConfig.from_model(cfg, train=True, photometric=tcfg.photometric, history_pool=tcfg.history_pool)
    dataset = ShardDataset(spec.shards, "train", data_cfg, seed=tcfg.seed)
    if len(dataset) == 0:
        raise TrainingError(f"{spec.shards}: the 'train' split has no keyframes (convert with --split all or train)")
    if tcfg.val_every and shards.read(columns=["sample_token"], split="val").num_rows == 0:
        raise TrainingError(f"{spec.shards}: --val-every {tcfg.val_every} needs val keyframes, and the 'val' split "
                            f"has none (convert with --split all, or train without --val-every)")
    if tcfg.batch_size % procs.world_size:
        raise TrainingError(f"--batch-size {tcfg.batch_size} is the global batch: it must be a multiple of the "
                            f"{procs.world_size} processes")
    plan = EpochPlan(tuple(int(s) for s in dataset.index.scene_of), tcfg.batch_size, tcfg.seed,
                     rank=procs.rank, world_size=procs.world_size)
    total_steps = tcfg.steps if tcfg.steps is not None else tcfg.epochs * plan.steps_per_epoch
    epochs = tcfg.epochs if tcfg.steps is None else max(1, math.ceil(total_steps / plan.steps_per_epoch))
    manifest_hash = shards.manifest_sha256()

    # ---------------------------------------------------------------- model, optimiser
    torch.manual_seed(tcfg.seed + procs.rank)      # dropout masks: per process
    model = GenAD(cfg).to(procs.device)
    optimizer, scheduler = build_optimizer(model, tcfg, plan.steps_per_epoch, epochs)
    step = 0
    if spec.resume:
        ckpt = load_checkpoint(out / "last.pt")
        # through from_dict, so that a field added since the checkpoint was written compares at its default
        if GenADConfig.from_dict(ckpt["config"]).to_dict() != cfg.to_dict():
            raise TrainingError(f"{out / 'last.pt'}: the checkpoint's model settings differ from the run's")
        trained_on = ckpt.get("shards", {}).get("manifest_sha256")
        if trained_on is not None and trained_on != manifest_hash:
            raise TrainingError(f"{out / 'last.pt'}: the run was trained on other shards (manifest sha256 "
                                f"{trained_on[:12]}…, {spec.shards} has {manifest_hash[:12]}…): resume on the same "
                                f"shards, or start a new run")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        step = int(ckpt["step"])
        states = ckpt["rng"]
        set_rng_state(states[procs.rank] if procs.rank < len(states) else states[0])
    elif (out / "last.pt").exists():    # checked by every process, so that all of them stop
        raise TrainingError(f"{out} already holds a run (last.pt): pass --resume to continue it, or another --out")
    if not spec.resume and procs.is_main:
        write_json(out / "config.json", {
            "format": RUN_FORMAT, "version": 1, "model": cfg.to_dict(), "train": tcfg.to_dict(),
            "shards": {"path": str(spec.shards), "manifest_sha256": manifest_hash, "schema_version": SCHEMA_VERSION},
            "world_size": procs.world_size, "parameters": count_parameters(model),
            "created": datetime.datetime.now().isoformat(timespec="seconds")}, compact=False)
    if step >= total_steps:
        return RunResult(step=step, total_steps=total_steps, start_step=step, out=out)

    net: torch.nn.Module = model
    if procs.distributed:
        if tcfg.device == "cuda":
            net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
        net = DistributedDataParallel(net, device_ids=[procs.local_rank] if tcfg.device == "cuda" else None)
    net.train()

    stop = total_steps if spec.stop_after is None else min(total_steps, spec.stop_after)
    loader = torch.utils.data.DataLoader(
        dataset, batch_sampler=StepBatches(plan, step, stop), num_workers=tcfg.workers, collate_fn=collate,
        worker_init_fn=worker_init, pin_memory=tcfg.device == "cuda",
        generator=torch.Generator().manual_seed(tcfg.seed),      # keeps the global RNG untouched
        prefetch_factor=4 if tcfg.workers else None, persistent_workers=False)
    gridmask = GridMask(p=tcfg.gridmask_p) if tcfg.gridmask_p > 0 else None
    params = [p for p in model.parameters() if p.requires_grad]
    log = _CsvLog(out / "train.csv", step) if procs.is_main else None
    result = RunResult(step=step, total_steps=total_steps, start_step=step, out=out)
    signalled = _StopSignal()

    from tqdm import tqdm
    bar = tqdm(total=stop, initial=step, desc="train", unit="step", dynamic_ncols=True,
               disable=not (spec.progress and procs.is_main))
    autocast = torch.autocast(device_type=procs.device.type, dtype=torch.bfloat16, enabled=tcfg.amp == "bf16")
    t_ready = time.perf_counter()
    try:
        for loader_batch in loader:
            t_data = time.perf_counter()
            batch = loader_batch.to_batch(procs.device, gridmask)
            with autocast:
                output = net(batch)
            loss = output.loss
            bad = not bool(torch.isfinite(loss).item())
            bad, interrupted = distributed.any_flags([bad, signalled.received], procs)
            if bad:
                _report_nonfinite(out, step, output.losses, distributed.gather(loader_batch.sample_tokens, procs),
                                  procs)
            loss.backward()
            if tcfg.grad_clip > 0:
                grad_norm = float(torch.nn.utils.clip_grad_norm_(params, tcfg.grad_clip))
            else:
                grad_norm = float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params
                                                                          if p.grad is not None])))
            lrs = [g["lr"] for g in optimizer.param_groups]
            optimizer.step()
            scheduler.step()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            if procs.device.type == "cuda":
                torch.cuda.synchronize()
            t_done = time.perf_counter()
            terms = _mean_over_processes({k: v.detach().float() for k, v in output.losses.items()}, procs)
            total = sum(terms.values())
            row = {"step": step, "epoch": (step - 1) // plan.steps_per_epoch,
                   "lr_backbone": lrs[0] if len(lrs) > 1 else "", "lr": lrs[-1], "loss": total, **terms,
                   "grad_norm": grad_norm, "samples_per_s": tcfg.batch_size / max(t_done - t_ready, 1e-9),
                   "data_wait": (t_data - t_ready) / max(t_done - t_ready, 1e-9), "step_s": t_done - t_ready}
            result.last_losses = terms
            if tcfg.val_every and (step % tcfg.val_every == 0 or step == stop) and step > 0:
                metrics = validate(model, spec, step, procs) if procs.is_main else None
                distributed.barrier(procs)
                if metrics is not None:
                    row.update(metrics)
                    result.validations.append({"step": step, **metrics})
                net.train()
            if log is not None:
                log.write(row)
            bar.set_postfix_str(_postfix(row), refresh=False)
            bar.update(1)
            result.step = step
            stopping = interrupted or step == stop
            if step % tcfg.ckpt_every == 0 or stopping:
                _save(out, model, optimizer, scheduler, cfg, tcfg, step, plan, manifest_hash, procs)
            if interrupted:
                result.stopped_early = True
                break
            t_ready = time.perf_counter()
    finally:
        bar.close()
        signalled.restore()
        if log is not None:
            log.close()
    result.stopped_early = result.stopped_early or step < total_steps
    return result


def check_fits(cfg: GenADConfig, shards_path: Path) -> None:
    """The model's perception range must lie inside the map patch the shards store (else map targets near the
    range's edge would be cut short without notice)."""
    from genad_data.shards.schema import MAP_PATCH_X_M, MAP_PATCH_Y_M

    (x0, x1), (y0, y1) = cfg.geometry.x_range_m, cfg.geometry.y_range_m
    if x0 < MAP_PATCH_X_M[0] or x1 > MAP_PATCH_X_M[1] or y0 < MAP_PATCH_Y_M[0] or y1 > MAP_PATCH_Y_M[1]:
        raise TrainingError(f"geometry.x_range_m {cfg.geometry.x_range_m} × y_range_m {cfg.geometry.y_range_m} "
                            f"does not fit the shards of {shards_path}: their map covers x {MAP_PATCH_X_M} × "
                            f"y {MAP_PATCH_Y_M} m (ego frame)")


def validate(model: GenAD, spec: RunSpec, step: int, procs: distributed.Processes) -> dict:
    """Predict the val split with the prior mean into ``out/val/step-N/``, score it (genad protocol) in-process
    and return the VAL_COLUMNS values. Runs without targets: no collectives, so rank 0 alone may run it."""
    from genad_eval.report import write_metrics_json
    from genad_eval.score import score_file
    from genad_model.training.predict import PredictSettings, predict_to_file

    folder = Path(spec.out) / "val" / f"step-{step}"
    path = folder / "predictions.json"
    meta = prediction_meta(model.config, spec.shards, step=step, checkpoint=None, latent="mean")
    predict_to_file(model, spec.shards, path, PredictSettings(split="val", max_scenes=spec.train.val_scenes),
                    meta, device=procs.device, progress=False)
    report = score_file(path, spec.shards, split="val", protocols=["genad"],
                        allow_partial=spec.train.val_scenes is not None)
    write_metrics_json(folder / "metrics.json", report)
    return headline_metrics(report)


def headline_metrics(report: dict, protocol: str = "genad") -> dict:
    """VAL_COLUMNS from a metrics report (NaN where a section is missing)."""
    section = report.get(protocol, {})
    nan = float("nan")

    def get(d, *keys):
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return nan
            d = d[k]
        return float(d) if isinstance(d, (int, float)) else nan

    return {"val_l2_3s": get(section, "planning", "l2_at_3s"),
            "val_collision_3s": get(section, "planning", "collision_at_3s"),
            "val_epa": get(section, "motion", "car", "epa"),
            "val_map_mAP": get(section, "map", "map.mean"),
            "val_det_mAP": get(section, "detection", "map")}


def prediction_meta(cfg: GenADConfig, shards_path: Path, step: int | None, checkpoint: str | None,
                    latent: str, samples: int = 1, seed: int = 0) -> dict:
    """The meta block of a GenAD predictions file; ``not_genad`` lists the settings that depart from GenAD."""
    return {"method": f"GenAD-{cfg.name}", "frame": "ego", "preset": cfg.name,
            "not_genad": list(not_genad_settings(cfg)),
            "uses_ego_status": bool(cfg.bev.use_ego_status), "uses_gt_command": True,
            "latent": latent if latent == "mean" else f"samples:{samples}:seed{seed}", "history": "recurrent",
            "checkpoint": checkpoint, "step": step,
            "shards": shards_meta(shards_path)}


# ------------------------------------------------------------------------------------------------ helpers

def _save(out: Path, model: GenAD, optimizer, scheduler, cfg: GenADConfig, tcfg: TrainConfig, step: int,
          plan: EpochPlan, manifest_hash: str, procs: distributed.Processes) -> None:
    states = distributed.gather(rng_state(), procs)       # every process's generators (a collective)
    if not procs.is_main:
        return
    content = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
               "config": cfg.to_dict(), "train": tcfg.to_dict(), "step": step,
               "epoch": (step - 1) // plan.steps_per_epoch if step else 0, "world_size": procs.world_size,
               "sampler": {"seed": tcfg.seed, "steps_per_epoch": plan.steps_per_epoch,
                           "global_batch": plan.global_batch},
               "shards": {"schema_version": SCHEMA_VERSION, "manifest_sha256": manifest_hash}, "rng": states}
    save_checkpoint(out / "checkpoints" / f"step-{step}.pt", content)
    save_checkpoint(out / "last.pt", content)


def _mean_over_processes(terms: dict[str, torch.Tensor], procs: distributed.Processes) -> dict[str, float]:
    names = sorted(terms)
    values = torch.stack([terms[n] for n in names])
    if procs.distributed:
        torch.distributed.all_reduce(values)
        values = values / procs.world_size
    return {n: float(v) for n, v in zip(names, values.cpu())}


def _report_nonfinite(out: Path, step: int, losses: dict, tokens: list, procs: distributed.Processes) -> None:
    breakdown = {k: float(v.detach().float()) for k, v in losses.items()}
    flat = [t for rank_tokens in tokens for t in rank_tokens]
    if procs.is_main:
        write_json(out / "nonfinite.json", {"step": step + 1, "losses": breakdown, "sample_tokens": flat},
                   compact=False)
    bad = ", ".join(f"{k}={v:g}" for k, v in breakdown.items() if not math.isfinite(v)) or "total"
    raise TrainingError(f"non-finite loss at step {step + 1} ({bad}); samples {', '.join(flat)}; "
                        f"breakdown in {out / 'nonfinite.json'}")


def _postfix(row: dict) -> str:
    text = f"loss {row['loss']:.3f}  {row['samples_per_s']:.2f} samples/s  wait {100 * row['data_wait']:.0f}%"
    if "val_l2_3s" in row:
        text += (f"  val L2@3s {row['val_l2_3s']:.2f} m  col {100 * row['val_collision_3s']:.1f}%  "
                 f"EPA {row['val_epa']:.2f}  map {row['val_map_mAP']:.3f}  det {row['val_det_mAP']:.3f}")
    return text


class _CsvLog:
    """train.csv: one row per step, each appended with a single ``write`` to a file opened for appending (a row is
    either wholly there or not at all). The header is fixed by the first row. On resume the rows after the
    checkpoint's step, and a torn last row, are dropped (the file is rewritten atomically) before appending."""

    def __init__(self, path: Path, resume_step: int) -> None:
        self.path = path
        self.columns: list[str] | None = None
        if path.exists():
            with path.open(newline="") as fh:
                rows = list(csv.reader(fh))
            if rows:
                self.columns = rows[0]
                kept = [r for r in rows[1:] if len(r) == len(self.columns) and r[0].isdigit()
                        and int(r[0]) <= resume_step]
                write_bytes(path, _csv_text([rows[0], *kept]).encode())
        path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def write(self, row: dict) -> None:
        lines = []
        if self.columns is None:
            self.columns = list(row) + [c for c in VAL_COLUMNS if c not in row]
            lines.append(self.columns)
        lines.append([_cell(row.get(c, "")) for c in self.columns])
        os.write(self.fd, _csv_text(lines).encode())

    def close(self) -> None:
        os.close(self.fd)


def _csv_text(rows: list[list[str]]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return buffer.getvalue()


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class _StopSignal:
    """SIGTERM / SIGINT: finish the current step, write a checkpoint, stop (resumable with --resume)."""

    def __init__(self) -> None:
        self.received = False
        self.previous = {}
        try:
            for sig in (signal.SIGTERM, signal.SIGINT):
                self.previous[sig] = signal.signal(sig, self._handle)
        except ValueError:      # not the main thread
            self.previous = {}

    def _handle(self, signum, frame) -> None:
        if self.received:        # a second signal: stop now
            raise KeyboardInterrupt
        self.received = True

    def restore(self) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
