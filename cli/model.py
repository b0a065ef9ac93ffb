"""``genad-model``: train GenAD from shards and write predictions.json."""
from __future__ import annotations

import click


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-model: the GenAD network in plain PyTorch.

    Its commands (`train`, `predict`) arrive with the network; this release has none yet.
    """


if __name__ == "__main__":
    main()
