"""``genad-eval``: score end-to-end driving predictions against the ground truth in the shards."""
from __future__ import annotations

import click


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """genad-eval: a standalone evaluator for planning, motion, map and detection.

    Its commands (`score`, `baseline`) arrive with the evaluator; this release has none yet.
    """


if __name__ == "__main__":
    main()
