"""``genad-model``: the GenAD network — describe a preset (training and prediction arrive with the training issue)."""
from __future__ import annotations

import click

from genad_model.config import PRESETS, preset


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-model: the GenAD network in plain PyTorch (docs/model.md)."""


@main.command()
@click.option("--preset", "preset_name", type=click.Choice(sorted(PRESETS)), default="tiny", show_default=True,
              help="model configuration")
def describe(preset_name: str) -> None:
    """Print a preset's configuration and its parameter count per component."""
    from genad_model.model import GenAD
    from genad_model.summary import describe as describe_model

    config = preset(preset_name)
    click.echo(describe_model(config, GenAD(config)))


if __name__ == "__main__":
    main()
