"""`corkit report` over fake run directories."""

import json

import numpy as np
import pandas as pd


def write_run(root, name, algo, seed, env="toy-cmdp", cor=False, final=1.0):
    d = root / name
    d.mkdir(parents=True)
    (d / "config.toml").write_text(
        f'[run]\nalgo = "{algo}"\nenv = "{env}"\nseed = {seed}\nsteps = 500\ncost_limit = 0.25\n\n'
        f'[cor]\nenabled = {str(cor).lower()}\nmode = "both"\n')
    n = 10
    pd.DataFrame({"iteration": range(n), "env_steps": np.arange(1, n + 1) * 50,
                  "ep_reward": np.linspace(0, final, n), "ep_cost": np.linspace(20, 10, n),
                  "ep_violations": np.full(n, 2.0), "cost_rate": np.linspace(0.4, 0.2, n),
                  "total_violations": np.arange(n) * 3.0}).to_csv(d / "metrics.csv", index=False)
    return d


def test_report_writes_markdown_json_and_plots(cli, tmp_path):
    root = tmp_path / "runs"
    for s in (0, 1):
        write_run(root, f"trc-{s}", "trc", s, final=2.0 + s)
        write_run(root, f"trccor-{s}", "trc", s, cor=True, final=4.0 + s)
    out = tmp_path / "report"
    res = cli("report", root / "trc-0", root / "trc-1", root / "trccor-0", root / "trccor-1", "--out", out)
    assert res.exit_code == 0, res.output
    assert "TRC+CoR" in res.output and "Cost (≤ 12.5)" in res.output
    assert {p.name for p in out.iterdir()} == {"report.md", "report.json", "learning_curves_toy-cmdp.png",
                                              "learning_curves_toy-cmdp.svg"}
    rows = json.loads((out / "report.json").read_text())["tables"][0]["rows"]
    assert [r["label"] for r in rows] == ["TRC", "TRC+CoR"]
    assert rows[1]["reward"]["mean"] == 4.5 and rows[1]["best"] == ["reward"]  # last row: 4, 5
    assert "**4.5 ± 0.71**" in (out / "report.md").read_text()


def test_report_json_stdout_and_group_by(cli, tmp_path):
    root = tmp_path / "runs"
    write_run(root, "a", "trc", 0)
    write_run(root, "b", "cpo", 0)
    res = cli("report", root, "--group-by", "algo", "--out", tmp_path / "r", "--json", "--no-plots")
    assert res.exit_code == 0, res.output
    assert [r["label"] for r in json.loads(res.output)["tables"][0]["rows"]] == ["TRC", "CPO"]


def test_report_refuses_mixed_tasks_in_one_line(cli, tmp_path):
    root = tmp_path / "runs"
    write_run(root, "a", "trc", 0)
    write_run(root, "b", "trc", 1, env="point-goal1")
    res = cli("report", root, "--out", tmp_path / "r", "--no-plots")
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "mixes tasks point-goal1, toy-cmdp" in lines[0] and not (tmp_path / "r").exists()


def test_report_out_that_cannot_be_a_folder(cli, tmp_path):
    write_run(tmp_path / "runs", "a", "trc", 0)
    (tmp_path / "afile").write_text("x")
    res = cli("report", tmp_path / "runs", "--out", tmp_path / "afile", "--no-plots")
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.output, res.output
    assert "is a file, not a folder; choose another --out" in lines[0]
    assert (tmp_path / "afile").read_text() == "x"


def test_report_missing_run(cli, tmp_path):
    res = cli("report", tmp_path / "nope")
    assert res.exit_code == 2 and "run directory" in res.output and "does not exist" in res.output
