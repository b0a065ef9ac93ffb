"""``make demo``: the whole loop on one CPU — synthesise a world, convert it to shards, train GenAD-tiny for a few
minutes, predict the val split, score it with every protocol beside the constant-velocity and ego-MLP baselines,
and draw the predictions."""
from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenes", default=8, type=click.IntRange(min=2), show_default=True, help="v1.0-mini scenes (the last ones are val)")
@click.option("--keyframes-per-scene", default=20, type=click.IntRange(min=2), show_default=True)
@click.option("--image-size", default="320x180", show_default=True, help="synthetic camera images, WxH")
@click.option("--train-steps", default=150, type=click.IntRange(min=1), show_default=True, help="GenAD-tiny optimiser steps (batch 4)")
@click.option("--workers", default=1, type=click.IntRange(min=0), show_default=True, help="data-loader processes")
@click.option("--seed", default=0, show_default=True)
@click.option("--pictures", default=3, type=click.IntRange(min=0), show_default=True, help="val keyframes drawn with their predictions")
def main(out_dir: Path, scenes: int, keyframes_per_scene: int, image_size: str, train_steps: int, workers: int,
         seed: int, pictures: int) -> None:
    """Synthesise, convert, train, predict, score and draw; prints where everything is."""
    import time

    from genad_data.atomic_io import write_bytes
    from genad_data.convert.pipeline import ConvertConfig, convert
    from genad_data.drawing import encode_png
    from genad_data.nuscenes.tables import NuScenesTables
    from genad_data.shards.inspect import format_report, inspect_shards
    from genad_data.shards.reader import Shards
    from genad_data.shards.show import keyframe_image
    from genad_data.synth.generate import SynthConfig, synthesize
    from genad_data.synth.preview import keyframe_preview, write_preview

    t_start = time.perf_counter()
    width, height = (int(v) for v in image_size.lower().split("x"))
    data = out_dir / "nuscenes"
    click.echo(f"[1/5] synthesising {scenes} scenes into {data} ...")
    summary = synthesize(SynthConfig(out_dir=data, num_scenes=scenes, keyframes_per_scene=keyframes_per_scene,
                                     seed=seed, image_width=width, image_height=height))
    png = out_dir / "keyframe.png"
    tables = NuScenesTables.load(data, summary.version)
    write_preview(png, keyframe_preview(data, summary.version, _busiest_keyframe(tables), tables=tables))
    shards_dir = out_dir / "shards"
    click.echo(f"[2/5] converting to {shards_dir} ...")
    converted = convert(ConvertConfig(dataroot=data, out_dir=shards_dir, version=summary.version), progress=False)
    shards_png = out_dir / "keyframe_from_shards.png"
    shards = Shards.open(shards_dir)
    write_bytes(shards_png, encode_png(keyframe_image(shards.keyframe(_busiest_keyframe(tables)))))
    click.echo(format_report(inspect_shards(shards)))

    # ------------------------------------------------------------------ train, predict
    from genad_model.config import preset
    from genad_model.training.config import tiny_train
    from genad_model.training.loop import RunSpec, TrainingError, prediction_meta, train
    from genad_model.training.predict import PredictionFailed, PredictSettings, load_model, predict_to_file

    run = out_dir / "run"
    click.echo(f"[3/5] training GenAD-tiny for {train_steps} steps into {run} ...")
    t_train = time.perf_counter()
    spec = RunSpec(shards=shards_dir, out=run, model=preset("tiny"),
                   train=tiny_train().replace(steps=train_steps, workers=workers, seed=seed,
                                              ckpt_every=train_steps),
                   resume=(run / "last.pt").exists())
    try:
        train(spec)
    except TrainingError as exc:
        raise click.ClickException(str(exc)) from None
    train_seconds = time.perf_counter() - t_train
    click.echo("[4/5] predicting the val split ...")
    model, ckpt = load_model(run / "last.pt")
    genad_predictions = out_dir / "predictions_genad_tiny.json"
    try:
        predict_to_file(model, shards_dir, genad_predictions, PredictSettings(split="val"),
                        prediction_meta(model.config, shards_dir, step=int(ckpt["step"]),
                                        checkpoint=str(run / "last.pt"), latent="mean"), progress=False)
    except PredictionFailed as exc:
        raise click.ClickException(f"{exc} (the demo needs val scenes: pass more --scenes)") from None

    # ------------------------------------------------------------------ score beside the baselines
    click.echo("[5/5] scoring with every protocol ...")
    from genad_eval.baselines import write_baseline
    from genad_eval.ground_truth import load_ground_truth
    from genad_eval.protocols import PROTOCOLS
    from genad_eval.report import comparison_table, write_metrics_json
    from genad_eval.score import score_file
    from genad_model.ego_mlp import write_ego_mlp

    val_gt = load_ground_truth(shards_dir, "val")
    files = {"GenAD-tiny": genad_predictions,
             "constant velocity": out_dir / "predictions_constant_velocity.json",
             "ego-MLP": out_dir / "predictions_ego_mlp.json"}
    write_baseline("constant-velocity", shards_dir, files["constant velocity"])
    write_ego_mlp(shards_dir, files["ego-MLP"], seed=seed)
    reports = {}
    for method, path in files.items():
        reports[method] = score_file(path, shards_dir, split="val", protocols=list(PROTOCOLS))
        write_metrics_json(path.with_name(path.stem.replace("predictions", "metrics") + ".json"), reports[method])
    table = comparison_table(reports, list(PROTOCOLS))
    write_bytes(out_dir / "results.md", (table + "\n").encode())

    # ------------------------------------------------------------------ pictures
    from genad_eval.pictures import prediction_picture
    from genad_eval.predictions import load_predictions

    known = set(val_gt)
    loaded, _ = load_predictions(genad_predictions, known, known)
    drawn = []
    for token in _spread(sorted(val_gt, key=lambda t: val_gt[t].timestamp_us if hasattr(val_gt[t], "timestamp_us")
                                else 0), pictures):
        path = out_dir / "pictures" / f"{token}.png"
        write_bytes(path, encode_png(prediction_picture(shards.keyframe(token), loaded.results[token])))
        drawn.append(path)

    click.echo("")
    click.echo(table)
    click.echo("")
    click.echo(f"dataset:     {data}  ({summary.counts['sample']} keyframes, {summary.seconds:.0f} s)")
    click.echo(f"shards:      {shards_dir}  ({converted.rows} rows)")
    click.echo(f"run:         {run}  (train.csv, last.pt; {train_seconds:.0f} s of training)")
    click.echo(f"predictions: {genad_predictions}")
    click.echo(f"scores:      {out_dir / 'results.md'} and metrics_*.json (val split, every protocol)")
    click.echo(f"pictures:    {', '.join(str(p) for p in drawn)}")
    click.echo(f"total:       {time.perf_counter() - t_start:.0f} s")


def _spread(items: list, n: int) -> list:
    if n <= 0 or not items:
        return []
    step = max(len(items) // n, 1)
    return items[step // 2::step][:n]


def _busiest_keyframe(tables) -> str:
    """The keyframe with the most boxes among those with a full 3 s future in their scene."""
    best, best_count = None, -1
    for sample in tables.records["sample"]:
        future, token = 0, sample["next"]
        while token and future < 6:
            future, token = future + 1, tables.get("sample", token)["next"]
        count = len(tables.annotation_tokens(sample["token"]))
        if future == 6 and count > best_count:
            best, best_count = sample["token"], count
    return best or tables.records["sample"][0]["token"]


if __name__ == "__main__":
    main()
