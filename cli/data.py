"""``genad-data``: synthesise nuScenes-format worlds (and, later, convert and inspect shards)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from genad_data.classes import LOCATIONS


def _image_size(value: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 640x360, got {value!r}") from None
    return w, h


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-data: nuScenes-format data for end-to-end driving: synthesise, convert to shards, inspect, show."""


@main.command()
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenes", "num_scenes", default=2, show_default=True, help="Number of scenes (20 s each by default).")
@click.option("--seed", default=0, show_default=True, help="Random seed; the same arguments give byte-identical output.")
@click.option("--keyframes-per-scene", default=40, show_default=True, help="Keyframes (2 Hz) per scene.")
@click.option("--location", type=click.Choice(LOCATIONS), default="singapore-onenorth", show_default=True,
              help="nuScenes location name the town is written under.")
@click.option("--image-size", default="640x360", show_default=True, help="Camera image size WxH (1600x900 matches nuScenes).")
@click.option("--no-images", is_flag=True, help="Do not render camera JPEGs (tables, LiDAR, maps and CAN are still written).")
@click.option("--version", default="v1.0-mini", show_default=True,
              type=click.Choice(["v1.0-mini", "v1.0-trainval", "v1.0-test"]), help="Dataset version folder; also picks the scene names.")
@click.option("--workers", default=1, show_default=True, help="Processes simulating scenes in parallel.")
@click.option("--sweeps", is_flag=True,
              help="Also the non-keyframe sample_data and ego_pose records (cameras 12 Hz, LIDAR_TOP 20 Hz, radars 13 Hz) "
                   "and radar keyframes, as nuScenes has them; keyframes stay as without. No files for them unless --sweep-blobs.")
@click.option("--sweep-blobs", is_flag=True,
              help="With --sweeps: write their files too (LIDAR_TOP ray cast per sweep: slow; camera JPEGs unless "
                   "--no-images; empty radar clouds).")
@click.option("--simulation-offset", default=0, show_default=True,
              help="Simulate scene i as drive offset+i: K gives other drives through the same town as the first K "
                   "scenes of a world without it (a held-out test world).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def synth(out: Path, num_scenes: int, seed: int, keyframes_per_scene: int, location: str, image_size: str,
          no_images: bool, version: str, workers: int, sweeps: bool, sweep_blobs: bool, simulation_offset: int,
          quiet: bool) -> None:
    """Write a synthetic driving dataset to OUT, laid out exactly like nuScenes.

    A procedural town (multi-lane roads, intersections, crosswalks, sidewalks) with traffic, pedestrians
    and parked objects; an ego vehicle with nuScenes' 6 cameras and LIDAR_TOP; the 13 JSON tables, the map
    expansion, CAN bus messages and splits.json. The nuScenes devkit loads the result.
    """
    from genad_data.synth.generate import SynthConfig, synthesize

    width, height = _image_size(image_size)
    try:
        cfg = SynthConfig(out_dir=out, version=version, num_scenes=num_scenes, keyframes_per_scene=keyframes_per_scene,
                          seed=seed, location=location, image_width=width, image_height=height,
                          write_images=not no_images, workers=workers, sweeps=sweeps, sweep_blobs=sweep_blobs,
                          simulation_offset=simulation_offset)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    summary = synthesize(cfg, progress=not quiet)
    counts = ", ".join(f"{v} {k}" for k, v in summary.counts.items() if k in ("scene", "sample", "sample_annotation", "instance", "sample_data"))
    click.echo(f"wrote {out} ({version}): {counts} in {summary.seconds:.1f} s")


@main.command()
@click.argument("dataroot", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--version", default="v1.0-mini", show_default=True, help="Dataset version folder.")
@click.option("--sample", "sample_token", default=None, help="Sample token (default: a keyframe in the middle).")
@click.option("--out", "out_png", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG to write.")
def preview(dataroot: Path, version: str, sample_token: str | None, out_png: Path) -> None:
    """Draw one keyframe of a nuScenes-format dataset: 6 cameras with boxes, and a bird's-eye view."""
    from genad_data.nuscenes.tables import DatasetError
    from genad_data.synth.preview import keyframe_preview, write_preview

    try:
        image = keyframe_preview(dataroot, version, sample_token)
    except DatasetError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    write_preview(out_png, image)
    click.echo(f"wrote {out_png}")


@main.command()
@click.argument("dataroot", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--version", default="v1.0-trainval", show_default=True, help="Table folder under DATAROOT (v1.0-trainval, v1.0-mini, ...).")
@click.option("--split", type=click.Choice(["train", "val", "test", "all"]), default="all", show_default=True,
              help="Scenes to convert: nuScenes' official split (or --splits, or the splits.json genad-data synth wrote).")
@click.option("--splits", "splits_file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help='Scene lists {"train": [names], "val": [...], "test": [...]} instead of the official ones.')
@click.option("--workers", default=1, show_default=True, help="Processes converting shards in parallel.")
@click.option("--image-scale", default=1.0, show_default=True, type=float,
              help="1.0 copies the JPEG bytes unchanged; e.g. 0.4 re-encodes at 640x360 and scales the intrinsics.")
@click.option("--no-images", is_flag=True, help="Store no image bytes (for sets written with `synth --no-images`).")
@click.option("--scenes-per-shard", default=10, show_default=True, help="Whole scenes per Parquet shard.")
@click.option("--resume", is_flag=True, help="Keep the shards of an interrupted run that verify; convert the rest.")
@click.option("--skip-bad", is_flag=True, help="Skip (and count in the manifest) samples or scenes with bad input.")
@click.option("--overwrite", is_flag=True,
              help="Replace the shard set in OUT: the new set is built beside it and swapped in only when complete.")
@click.option("--verify-images", type=click.Choice(["header", "full"]), default="header", show_default=True,
              help="header: each JPEG's markers give the size its record claims; full: also decode every image.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def convert(dataroot: Path, out: Path, version: str, split: str, workers: int, image_scale: float, no_images: bool,
            scenes_per_shard: int, resume: bool, skip_bad: bool, overwrite: bool, verify_images: str, quiet: bool,
            splits_file: Path | None) -> None:
    """Convert the nuScenes-format logs in DATAROOT into Parquet shards in OUT (one row per keyframe).

    OUT must be new or empty, unless --resume continues the set in it or --overwrite replaces it."""
    from genad_data.convert.pipeline import ConvertConfig, Interrupted
    from genad_data.convert.pipeline import convert as run
    from genad_data.nuscenes.tables import DatasetError

    try:
        cfg = ConvertConfig(dataroot=dataroot, out_dir=out, version=version, split=split, workers=workers,
                            image_scale=image_scale, include_images=not no_images,
                            scenes_per_shard=scenes_per_shard, resume=resume, skip_bad=skip_bad,
                            splits_file=splits_file, overwrite=overwrite, verify_images=verify_images)
        summary = run(cfg, progress=not quiet)
    except (DatasetError, ValueError) as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:     # not expected (writes are reported as OutputError): still one line
        click.echo(f"error: {exc.filename or out}: {exc.strerror or exc}", err=True)
        sys.exit(2)
    except Interrupted as exc:
        kept = "the set it was to replace is untouched" if overwrite else "completed shards are kept: --resume continues"
        click.echo(f"error: {out}: {exc}; {kept}", err=True)
        sys.exit(128 + exc.signum)
    click.echo(f"wrote {summary.rows} keyframes in {summary.shards} shards to {out} "
               f"({summary.reused_shards} reused{', replacing the previous set' if summary.replaced else ''}) "
               f"in {summary.seconds:.1f} s; skipped: " + ", ".join(f"{v} {k}" for k, v in summary.skipped.items()))


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--verify", is_flag=True, help="Also check every shard's bytes against the manifest's SHA-256.")
@click.option("--allow-partial", is_flag=True,
              help="Accept an incomplete set (interrupted conversion, shards missing): summarise what is there.")
def inspect(shards: Path, as_json: bool, verify: bool, allow_partial: bool) -> None:
    """Summarise SHARDS: scenes, keyframes, boxes and map elements per class, commands, CAN coverage, skips.

    Always checks the manifest, each shard's footer, row count and schema, and the page checksums of the columns
    read; --verify checks every byte of every shard."""
    from genad_data.shards.inspect import format_report, inspect_shards
    from genad_data.shards.reader import ShardError, Shards

    try:
        report = inspect_shards(Shards.open(shards, allow_partial=allow_partial), verify=verify)
    except ShardError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    click.echo(json.dumps(report, indent=1) if as_json else format_report(report))


@main.command()
@click.argument("shards", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--sample", "sample_token", required=True, help="Sample token of the keyframe.")
@click.option("--out", "out_png", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG to write.")
def show(shards: Path, sample_token: str, out_png: Path) -> None:
    """Draw one keyframe of SHARDS: the bird's-eye view beside the 6 cameras with the boxes projected."""
    from genad_data.atomic_io import write_bytes
    from genad_data.drawing import encode_png
    from genad_data.shards.reader import ShardError, Shards
    from genad_data.shards.show import keyframe_image

    try:
        kf = Shards.open(shards).keyframe(sample_token)
    except (ShardError, KeyError) as exc:
        click.echo(f"error: {exc.args[0]}", err=True)
        sys.exit(2)
    write_bytes(out_png, encode_png(keyframe_image(kf)))
    click.echo(f"wrote {out_png}")


if __name__ == "__main__":
    main()
