"""`corkit report` says what its runs can and cannot show, labels a one-seed figure as such,
and a failed report leaves no folder it created."""

import errno
import json
import os
import re

from cli_helpers import one_error_line
from test_report_cli import write_run

from corkit import fsio

SHORT = ("toy-cmdp: 4 run(s) of 500 env steps, 2 seed(s) a row, one cost budget: short runs. They show how "
         "these agents compare after 500 steps at this budget, not the paper's result (agents trained "
         "1,000,000+ steps, 5 seeds), nor whether a difference lasts once the agents converge.")
FEW_SEEDS = ("toy-cmdp: 2 seeds in the smallest row: the 95% intervals are wide, so only a large difference "
             "is more than noise.")


def _runs(root):
    paths = []
    for s in (0, 1):
        paths.append(write_run(root, f"trc-{s}", "trc", s))
        paths.append(write_run(root, f"trccor-{s}", "trc", s, cor=True))
    return paths


def test_the_report_says_what_its_runs_can_and_cannot_show(cli, tmp_path):
    out = tmp_path / "report"
    res = cli("report", *_runs(tmp_path / "runs"), "--out", out, "--no-plots")
    assert res.exit_code == 0, res.output
    console = " ".join(res.output.split())
    assert SHORT in console and FEW_SEEDS in console
    md = (out / "report.md").read_text()
    assert md.endswith(f"## What these runs can and cannot show\n\n- {SHORT}\n- {FEW_SEEDS}\n")
    assert json.loads((out / "report.json").read_text())["scope"] == [SHORT, FEW_SEEDS]


def test_one_seed_over_budget(cli, tmp_path):
    run = write_run(tmp_path / "runs", "a", "trc", 0)
    metrics = (run / "metrics.csv").read_text().replace(",10.0,", ",40.0,")  # the last ep_cost, over 12.5
    (run / "metrics.csv").write_text(metrics)
    out = tmp_path / "report"
    res = cli("report", run, "--out", out)
    assert res.exit_code == 0, res.output
    scope = json.loads((out / "report.json").read_text())["scope"]
    assert scope[1:] == ["toy-cmdp: one seed a row, so a difference between rows may be seed noise and no "
                         "interval can tell.",
                         "toy-cmdp: no agent ends within the cost budget of 12.5: the comparison is between "
                         "agents that are not yet safe."]
    # the figure's title does not promise a spread over seeds it cannot have
    titles = re.findall(r"<!-- (toy-cmdp: [^>]*) -->", (out / "learning_curves_toy-cmdp.svg").read_text())
    assert titles == ["toy-cmdp: one seed per line (n = 1), no spread to show"]


def test_a_report_that_fails_leaves_no_folder_it_created(cli, tmp_path, monkeypatch):
    runs = _runs(tmp_path / "runs")

    def full_disk(path, text):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(fsio, "write_text", full_disk)
    out = tmp_path / "new" / "report"
    line = one_error_line(cli("report", *runs, "--out", out))  # with plots: they were written first
    assert line == (f"error: {out / 'report.md'}: No space left on device (ENOSPC); files saved earlier are "
                    f"unchanged; free some space or choose another location")
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.md").write_text("mine")
    assert cli("report", *runs, "--out", kept, "--no-plots").exit_code == 2
    assert [p.name for p in kept.iterdir()] == ["notes.md"]
