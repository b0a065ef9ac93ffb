"""``genad-eval``: score end-to-end driving predictions against the ground truth in the shards."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import click

PROTOCOL_CHOICES = ["genad", "vad", "uniad", "bevplanner", "strict", "pdms", "all"]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-eval: a standalone evaluator for planning, motion, map and detection (predictions.json vs shards)."""


@main.command()
@click.argument("predictions", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--gt", "gt_path", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="The shards folder (genad-data convert output) [default: the one named by the predictions' "
                   "meta.shards, if its manifest is unchanged].")
@click.option("--split", default="val", show_default=True, type=click.Choice(["train", "val", "test", "all"]))
@click.option("--protocol", default="genad", show_default=True, type=click.Choice(PROTOCOL_CHOICES),
              help="Which published evaluation to reproduce (all: every one).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path), help="Write metrics.json here.")
@click.option("--markdown", "md_path", type=click.Path(dir_okay=False, path_type=Path), help="Write a Markdown report.")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False, path_type=Path), help="Write PNG plots here.")
@click.option("--pdms-samples", "pdms_samples_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write the pdms protocol's per-sample table here (JSON lines: every sub-metric and the deciding "
                   "step per sample, for debugging).")
@click.option("--allow-partial", is_flag=True, help="Score the samples present and report how many are missing.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes reading predictions.json and scoring the sections [default: the CPU count, at most 8].")
def score(predictions: Path, gt_path: Path | None, split: str, protocol: str, json_path: Path | None,
          md_path: Path | None, plots_dir: Path | None, pdms_samples_path: Path | None, allow_partial: bool,
          workers: int) -> None:
    """Score PREDICTIONS (predictions.json) against the ground truth in the shards."""
    import signal

    from genad_data.shards.reader import ShardError
    from genad_eval.predictions import PredictionError
    from genad_eval.protocols import PROTOCOLS, headline_keys
    from genad_eval.report import ReportError, check_outputs, console_report, write_reports
    from genad_eval.score import score_file, shards_from_meta

    def stop(signum, frame):            # SIGTERM: leave through SystemExit, so that worker pools are stopped
        raise SystemExit(128 + signum)

    from genad_eval.score import PDMS

    names = [*PROTOCOLS, PDMS] if protocol == "all" else [protocol]
    if workers is None:
        workers = min(os.cpu_count() or 1, 8)
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        if pdms_samples_path and PDMS not in names:
            raise ReportError(f"--pdms-samples {pdms_samples_path}: needs --protocol pdms or all")
        check_outputs(predictions, gt_path, json_path, md_path, plots_dir, names, pdms_samples_path)   # first
        if gt_path is None:
            gt_path = shards_from_meta(predictions)
            click.echo(f"shards: {gt_path} (meta.shards of {predictions})", err=True)
            check_outputs(predictions, gt_path, json_path, md_path, plots_dir, names, pdms_samples_path)
        report = score_file(predictions, gt_path, split=split, protocols=names, allow_partial=allow_partial,
                            workers=workers)
        headlines = headline_keys([n for n in names if n != PDMS])
        click.echo(console_report(report, headlines))
        for p in write_reports(report, headlines, json_path, md_path, plots_dir, pdms_samples_path):
            click.echo(f"plot: {p}")
    except (PredictionError, ShardError, ReportError) as exc:
        message = " ".join(str(exc).split())            # one line, whatever a message holds
        click.echo(f"error: {message if len(message) <= 2000 else message[:2000] + '…'}", err=True)
        sys.exit(2)
    finally:
        signal.signal(signal.SIGTERM, previous)


@main.command()
@click.argument("name", type=click.Choice(["stationary", "constant-velocity", "ego-mlp", "oracle"]))
@click.option("--gt", "gt_path", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="The shards folder.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="predictions.json to write.")
@click.option("--split", default="val", show_default=True, type=click.Choice(["train", "val", "test", "all"]),
              help="Samples to predict (ego-mlp trains on the train split).")
@click.option("--frame", default="ego", show_default=True, type=click.Choice(["ego", "lidar"]))
@click.option("--seed", default=0, show_default=True, help="Seed of the ego-MLP's training.")
def baseline(name: str, gt_path: Path, out_path: Path, split: str, frame: str, seed: int) -> None:
    """Write the predictions of a reference method: stationary, constant-velocity, ego-mlp or oracle."""
    from genad_data.shards.reader import ShardError
    from genad_eval.predictions import PredictionError

    try:
        if name == "ego-mlp":      # learned, needs torch: on the model side
            from genad_model.ego_mlp import write_ego_mlp

            n = write_ego_mlp(gt_path, out_path, split=split, frame=frame, seed=seed)
        else:
            from genad_eval.baselines import write_baseline

            n = write_baseline(name, gt_path, out_path, split=split, frame=frame)
    except (PredictionError, ShardError) as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    click.echo(f"wrote {out_path}: {name}, {n} samples, {frame} frame")


if __name__ == "__main__":
    main()
