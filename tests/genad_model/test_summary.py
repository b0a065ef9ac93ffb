"""The parameter table and ``genad-model describe``."""
from click.testing import CliRunner

from cli.model import main
from genad_model.config import tiny
from genad_model.model import GenAD
from genad_model.summary import parameter_table


def test_parameter_table_rows_add_up_to_the_model():
    model = GenAD(tiny())
    rows = parameter_table(model)
    assert rows[-1][0] == "total"
    assert rows[-1][1] == sum(p.numel() for p in model.parameters())
    assert {r[0] for r in rows[:-1]} == {"backbone", "bev_encoder", "agent_decoder", "map_decoder", "scene",
                                          "prior", "generator"}


def test_describe_prints_the_config_and_the_total():
    result = CliRunner().invoke(main, ["describe", "--preset", "tiny"])
    assert result.exit_code == 0, result.output
    total = sum(p.numel() for p in GenAD(tiny()).parameters())
    assert '"name": "tiny"' in result.output and f"{total:,}" in result.output


def test_describe_rejects_an_unknown_preset():
    result = CliRunner().invoke(main, ["describe", "--preset", "huge"])
    assert result.exit_code != 0 and "huge" in result.output
