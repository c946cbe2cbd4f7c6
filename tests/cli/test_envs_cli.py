import json

from cli_helpers import json_output


def test_help_lists_subcommands(cli):
    res = cli("--help")
    assert res.exit_code == 0
    assert "envs" in res.output and "bench" in res.output


def test_envs_list_json_has_toy(cli):
    res = cli("envs", "list", "--json")
    assert res.exit_code == 0, res.output
    rows = {r["id"]: r for r in json.loads(res.output)}
    assert rows["toy-cmdp"]["obs dim"] == 2 and rows["toy-cmdp"]["episode length"] == 50


def test_unknown_env_one_line_exit_2(cli):
    res = cli("envs", "check", "no-such-task")
    assert res.exit_code == 2
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "unknown task id 'no-such-task'" in lines[0]
    assert "toy-cmdp" in lines[0] and "Traceback" not in res.output


def test_invalid_option_is_usage_error(cli):
    res = cli("envs", "check", "toy-cmdp", "--episodes", "0")
    assert res.exit_code == 2 and "Traceback" not in res.output


def test_envs_check_json(cli):
    res = cli("envs", "check", "toy-cmdp", "-n", "2", "--json")
    out = json_output(res)
    assert out["steps"] == 100 and out["episodes"] == 2 and out["obs_dim"] == 2
