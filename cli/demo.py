"""``make demo``: synthesise a small world, convert it to shards, print the inspect summary, draw a keyframe,
and score a baseline planner under every protocol."""
from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenes", default=2, show_default=True)
@click.option("--keyframes-per-scene", default=20, show_default=True)
@click.option("--seed", default=0, show_default=True)
def main(out_dir: Path, scenes: int, keyframes_per_scene: int, seed: int) -> None:
    """Write a small synthetic nuScenes-format dataset, convert it, and draw one keyframe from each."""
    from genad_data.atomic_io import write_bytes, write_json
    from genad_data.convert.pipeline import ConvertConfig, convert
    from genad_data.drawing import encode_png
    from genad_data.nuscenes.tables import NuScenesTables
    from genad_data.shards.inspect import format_report, inspect_shards
    from genad_data.shards.reader import Shards
    from genad_data.shards.show import keyframe_image
    from genad_data.synth.generate import SynthConfig, synthesize
    from genad_data.synth.preview import keyframe_preview, write_preview

    data = out_dir / "nuscenes"
    summary = synthesize(SynthConfig(out_dir=data, num_scenes=scenes, keyframes_per_scene=keyframes_per_scene, seed=seed))
    png = out_dir / "keyframe.png"
    tables = NuScenesTables.load(data, summary.version)
    write_preview(png, keyframe_preview(data, summary.version, _busiest_keyframe(tables), tables=tables))
    shards_dir = out_dir / "shards"
    converted = convert(ConvertConfig(dataroot=data, out_dir=shards_dir, version=summary.version), progress=False)
    shards_png = out_dir / "keyframe_from_shards.png"
    shards = Shards.open(shards_dir)
    write_bytes(shards_png, encode_png(keyframe_image(shards.keyframe(_busiest_keyframe(tables)))))
    click.echo(format_report(inspect_shards(shards)))
    click.echo("")
    # A baseline planner scored under every protocol.
    from genad_eval import baselines
    from genad_eval.ground_truth import load_ground_truth
    from genad_eval.protocols import PROTOCOLS, headline_keys
    from genad_eval.report import console_report, write_metrics_json
    from genad_eval.score import score_file

    predictions = out_dir / "predictions_constant_velocity.json"
    write_json(predictions, baselines.constant_velocity(load_ground_truth(shards_dir, "val")))
    report = score_file(predictions, shards_dir, split="val", protocols=list(PROTOCOLS))
    metrics = out_dir / "metrics_constant_velocity.json"
    write_metrics_json(metrics, report)
    click.echo(console_report(report, headline_keys(list(PROTOCOLS))))
    click.echo("")
    click.echo(f"dataset:  {data}  ({summary.counts['sample']} keyframes, {summary.counts['sample_annotation']} boxes,"
               f" {summary.seconds:.0f} s)")
    click.echo(f"shards:   {shards_dir}  ({converted.rows} rows, {converted.seconds:.0f} s)")
    click.echo(f"scores:   {metrics} (constant-velocity baseline, val split, every protocol)")
    click.echo(f"pictures: {png} (from the nuScenes files), {shards_png} (from the shards)")


def _busiest_keyframe(tables) -> str:
    """The keyframe with the most boxes among those with a full 3 s future in their scene."""
    best, best_count = None, -1
    for sample in tables.records["sample"]:
        future, token = 0, sample["next"]
        while token and future < 6:
            future, token = future + 1, tables.get("sample", token)["next"]
        count = len(tables.annotations_of.get(sample["token"], []))
        if future == 6 and count > best_count:
            best, best_count = sample["token"], count
    return best or tables.records["sample"][0]["token"]


if __name__ == "__main__":
    main()
