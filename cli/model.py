"""``genad-model``: describe, train, predict and benchmark GenAD (docs/training.md, docs/model.md)."""
from __future__ import annotations

import os
from pathlib import Path

import click

from genad_model.config import PRESETS, preset

ABLATIONS = {"no-e2a": "interaction.ego_agent_interaction=false",
             "no-tpm": "trajectory.trajectory_prior=false",
             "no-lftg": "trajectory.latent_generation=false"}


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-model: the GenAD network in plain PyTorch (docs/model.md, docs/training.md)."""


@main.command()
@click.option("--preset", "preset_name", type=click.Choice(sorted(PRESETS)), default="tiny", show_default=True,
              help="model configuration")
def describe(preset_name: str) -> None:
    """Print a preset's configuration and its parameter count per component."""
    from genad_model.model import GenAD
    from genad_model.summary import describe as describe_model

    config = preset(preset_name)
    click.echo(describe_model(config, GenAD(config)))


# Options that only control how a run proceeds: on --resume these may change, everything else is the run's own.
_RUN_CONTROL = ("steps", "epochs", "workers", "threads", "device", "ckpt_every", "val_every", "val_scenes")


@main.command()
@click.argument("shards", type=click.Path(file_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="run folder [default: a new runs/<preset>-<date>-<time>/]")
@click.option("--preset", "preset_name", type=click.Choice(sorted(PRESETS)), default="tiny", show_default=True)
@click.option("--set", "settings", multiple=True, metavar="SECTION.FIELD=VALUE",
              help="any model setting (e.g. bev.use_ego_status=true) or train.FIELD; repeatable")
@click.option("--ablation", type=click.Choice(sorted(ABLATIONS)), multiple=True,
              help="the paper's ablations: w/o ego-agent interaction, trajectory prior, latent generation")
@click.option("--steps", type=click.IntRange(min=1), default=None, help="optimiser steps (overrides --epochs)")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="epochs [preset: 60]")
@click.option("--batch-size", type=click.IntRange(min=1), default=None, help="GLOBAL batch, split over processes [preset]")
@click.option("--lr", type=click.FloatRange(min=0, min_open=True), default=None, help="base learning rate [preset]")
@click.option("--workers", type=click.IntRange(min=0), default=None, help="data-loader processes per training process [2]")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch intra-op threads per process [1]")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="[0]")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default=None, help="[cpu]")
@click.option("--amp", type=click.Choice(["off", "bf16"]), default=None, help="mixed precision [off]")
@click.option("--pretrained", type=click.Path(dir_okay=False, exists=True), default=None,
              help="a local torchvision ResNet state dict for the backbone")
@click.option("--ckpt-every", type=click.IntRange(min=1), default=None, help="checkpoint every N steps (and at the end)")
@click.option("--val-every", type=click.IntRange(min=0), default=None, help="predict and score the val split every N steps [0: off]")
@click.option("--val-scenes", type=click.IntRange(min=1), default=None, help="validate on the first K val scenes only")
@click.option("--resume", is_flag=True, help="continue the run in --out from its last.pt")
@click.option("--stop-after", type=click.IntRange(min=1), default=None, help="stop (with a checkpoint) once N steps are done")
@click.option("--no-progress", is_flag=True, help="no progress bar")
def train(shards: Path, out_dir: Path | None, preset_name: str, settings: tuple[str, ...], ablation: tuple[str, ...],
          steps, epochs, batch_size, lr, workers, threads, seed, device, amp, pretrained, ckpt_every, val_every,
          val_scenes, resume: bool, stop_after, no_progress: bool) -> None:
    """Train GenAD on the 'train' split of SHARDS (torchrun --nproc_per_node N $(which genad-model) train ... for DDP)."""
    from genad_model.training.loop import RunSpec, TrainingError, read_run_config
    from genad_model.training.loop import train as run_training

    given = {"steps": steps, "epochs": epochs, "batch_size": batch_size, "lr": lr, "workers": workers,
             "threads": threads, "seed": seed, "device": device, "amp": amp, "ckpt_every": ckpt_every,
             "val_every": val_every, "val_scenes": val_scenes}
    given = {k: v for k, v in given.items() if v is not None}
    try:
        if resume:
            if out_dir is None:
                raise click.UsageError("--resume needs --out RUN (the run folder to continue)")
            model_cfg, train_cfg, _ = read_run_config(out_dir)
            fixed = sorted(k for k in given if k not in _RUN_CONTROL) + (["--set"] if settings else []) + (
                ["--ablation"] if ablation else []) + (["--pretrained"] if pretrained else [])
            if fixed:
                raise click.UsageError(f"--resume continues the run as configured; these options cannot change: "
                                       f"{', '.join(fixed)}")
            if steps is not None and "epochs" not in given:
                given["steps"] = steps
            train_cfg = train_cfg.replace(**given)
        else:
            model_cfg, train_cfg = build_configs(preset_name, settings, ablation, given, pretrained)
        if "epochs" in given and "steps" not in given:
            train_cfg = train_cfg.replace(steps=None)
        spec = RunSpec(shards=shards, out=out_dir, model=model_cfg, train=train_cfg, resume=resume,
                       stop_after=stop_after, progress=not no_progress)
        result = run_training(spec)     # out_dir None: a new runs/<preset>-<date>-<time>/, printed by the loop
    except (TrainingError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    if int(os.environ.get("RANK", "0")) == 0:
        state = "stopped" if result.stopped_early else "done"
        click.echo(f"{state} at step {result.step} of {result.total_steps}: {result.out / 'last.pt'}")


def build_configs(preset_name: str, settings, ablation, given: dict, pretrained: str | None):
    """The model and training settings of a new run from the command line's choices."""
    import dataclasses

    from genad_model.config import apply_overrides
    from genad_model.training.config import apply_train_overrides, train_preset

    model_over, train_over = {}, {}
    for item in [ABLATIONS[a] for a in ablation] + list(settings):
        if "=" not in item:
            raise click.UsageError(f"--set {item!r}: expected SECTION.FIELD=VALUE")
        key, value = item.split("=", 1)
        key = key.strip()
        if key.startswith("train."):
            train_over[key[len("train."):]] = value
        else:
            model_over[key] = value
    model_cfg = apply_overrides(preset(preset_name), model_over)
    if pretrained:
        model_cfg = model_cfg.replace(backbone=dataclasses.replace(model_cfg.backbone, pretrained_path=str(pretrained)))
    train_cfg = apply_train_overrides(train_preset(preset_name), train_over).replace(**given)
    return model_cfg, train_cfg


@main.command()
@click.argument("checkpoint", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("shards", type=click.Path(file_okay=False, path_type=Path))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="predictions.json to write")
@click.option("--split", default="val", show_default=True, type=click.Choice(["train", "val", "test", "all"]))
@click.option("--mean", "latent", flag_value="mean", default=True, help="use the prior mean (default)")
@click.option("--samples", type=click.IntRange(min=1), default=None, help="average K latent samples from the prior instead")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="seed of the latent samples")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--decimals", type=click.IntRange(min=0), default=3, show_default=True, help="round positions and scores")
@click.option("--batch-size", type=click.IntRange(min=1), default=4, show_default=True, help="scenes predicted side by side")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--max-scenes", type=click.IntRange(min=1), default=None, help="only the first K scenes of the split")
@click.option("--no-progress", is_flag=True)
def predict(checkpoint: Path, shards: Path, out_path: Path, split: str, latent, samples, seed: int, device: str,
            decimals: int, batch_size: int, threads: int, max_scenes, no_progress: bool) -> None:
    """Predict every keyframe of a split with a trained checkpoint, walking each scene with the cached BEV."""
    import torch

    from genad_model.training.checkpoint import CheckpointError
    from genad_model.training.loop import prediction_meta
    from genad_model.training.predict import PredictionFailed, PredictSettings, load_model, predict_to_file

    torch.set_num_threads(threads)
    try:
        model, ckpt = load_model(checkpoint, device)
        mode = "samples" if samples else "mean"
        settings = PredictSettings(split=split, latent=mode, samples=samples or 1, seed=seed, decimals=decimals,
                                   batch_size=batch_size, max_scenes=max_scenes)
        meta = prediction_meta(model.config, shards, step=int(ckpt["step"]), checkpoint=str(checkpoint),
                               latent=mode, samples=samples or 1, seed=seed)
        n = predict_to_file(model, shards, out_path, settings, meta, device=device, progress=not no_progress)
    except (CheckpointError, PredictionFailed, ValueError, FileNotFoundError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(f"{out_path}: {n} samples ({split}); score with: genad-eval score {out_path}")


@main.command()
@click.option("--preset", "preset_name", type=click.Choice(sorted(PRESETS)), default="tiny", show_default=True)
@click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="measure the data loader on real shards (else synthetic batches)")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=None, help="[preset's global batch]")
@click.option("--steps", type=click.IntRange(min=1), default=10, show_default=True, help="timed steps per measurement")
@click.option("--amp", type=click.Choice(["off", "bf16"]), default="off", show_default=True)
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--workers", type=click.IntRange(min=0), default=2, show_default=True, help="data-loader processes")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path), default=None)
def benchmark(preset_name: str, shards, device: str, batch_size, steps: int, amp: str, threads: int, workers: int,
              json_path) -> None:
    """Training, recurrent inference and data-loader samples/s, peak memory, FLOP/s against the matmul peak."""
    from genad_model.training.benchmark import BenchmarkSettings, format_benchmark, run_benchmark

    try:
        report = run_benchmark(BenchmarkSettings(preset=preset_name, shards=shards, device=device,
                                                 batch_size=batch_size, steps=steps, amp=amp, threads=threads,
                                                 workers=workers))
    except ValueError as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(format_benchmark(report))
    if json_path:
        from genad_data.atomic_io import write_json
        write_json(json_path, report, compact=False)


if __name__ == "__main__":
    main()
