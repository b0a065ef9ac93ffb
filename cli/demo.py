"""``make demo``: synthesise a small world and draw one of its keyframes."""
from __future__ import annotations

from pathlib import Path

import click


@click.command()
@click.option("--out", "out_dir", default="demo_out", show_default=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenes", default=2, show_default=True)
@click.option("--keyframes-per-scene", default=20, show_default=True)
@click.option("--seed", default=0, show_default=True)
def main(out_dir: Path, scenes: int, keyframes_per_scene: int, seed: int) -> None:
    """Write a small synthetic nuScenes-format dataset and a PNG of one keyframe."""
    from genad_data.synth.generate import SynthConfig, synthesize
    from genad_data.synth.preview import keyframe_preview, write_preview

    data = out_dir / "nuscenes"
    summary = synthesize(SynthConfig(out_dir=data, num_scenes=scenes, keyframes_per_scene=keyframes_per_scene, seed=seed))
    png = out_dir / "keyframe.png"
    write_preview(png, keyframe_preview(data, summary.version))
    click.echo(f"dataset:  {data}  ({summary.counts['sample']} keyframes, {summary.counts['sample_annotation']} boxes,"
               f" {summary.seconds:.0f} s)")
    click.echo(f"picture:  {png}")


if __name__ == "__main__":
    main()
