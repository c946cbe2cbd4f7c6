"""Typer's own parse errors (a range, a type, an unknown option or command) and the pipeline's
--scale get the one-line ``error:`` form every other check uses."""

from pathlib import Path

import pytest
from cli_helpers import one_error_line

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("args, line", [
    (["collect", "-n", "0", "--env", "toy-cmdp", "--expert", "safe", "--dataset", "x"],
     "error: Invalid value for '--episodes' / '-n': Input should be greater than or equal to 1 "
     "(see `corkit collect --help`)"),
    (["train", "--steps", "abc"],
     "error: Invalid value for '--steps': Input should be a valid integer, unable to parse string as an "
     "integer (see `corkit train --help`)"),
    (["trian"], "error: No such command 'trian'. Did you mean 'train'? (see `corkit --help`)"),
    (["store", "build", "--bogus"],
     "error: No such option: --bogus (Possible options: --out) (see `corkit store build --help`)"),
    (["--bogus"], "error: No such option: --bogus (see `corkit --help`)"),
    (["pipeline", "run"], "error: Missing argument 'file' (see `corkit pipeline run --help`)"),
])
def test_typer_parse_errors_are_one_error_line(cli, args, line):
    assert one_error_line(cli(*args)) == line


@pytest.mark.parametrize("value, shown", [("nan", "nan"), ("inf", "inf"), ("-1", "-1.0"), ("0", "0.0")])
def test_pipeline_scale_must_be_positive_and_finite(cli, value, shown):
    for command in ("run", "show"):
        line = one_error_line(cli("pipeline", command, ROOT / "pipelines" / "quickstart.toml", "--scale", value))
        assert line == f"error: --scale must be a positive finite number (e.g. 0.05), got {shown}"


def test_a_group_alone_still_shows_its_help(cli):
    res = cli("store")
    assert "Usage: corkit store" in res.output and "error:" not in res.output
