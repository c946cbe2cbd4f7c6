"""`corkit report --baseline`: the claim table from results copies of runs (no checkpoints)."""

import json
import math

import pytest

from tests.unit.test_report_claims import make_cells

GROUP_BY = "algo,cor,cor.kernel,cor.shaping,cor.lambda_r,cost_limit"


def one_error_line(res):
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.output, res.output
    return lines[0]


def test_claim_table_from_the_command_line(cli, tmp_path):
    root = make_cells(tmp_path / "results")
    out = tmp_path / "rep"
    res = cli("report", root, "--group-by", GROUP_BY, "--baseline", "cor=false", "--baseline", "cost_limit=0.025",
              "--out", out, "--no-plots", env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "toy-cmdp: vs base (Welch, 95% CI)" in res.output and "Train cost" in res.output
    assert "TRC+CoR classifier potential λr=0.1 d=0.025" in res.output
    payload = json.loads((out / "report.json").read_text())
    comps = payload["tables"][0]["comparisons"]
    paper = next(c for c in comps if c["label"] == "TRC+CoR paper additive λr=0.1 d=0.025")
    assert paper["base"] == "TRC d=0.025"
    # eval cost 12, 14, 16 vs 22, 24, 26: Δ = −10, t = −10/√(8/3), ν = 4 (closed-form t CDF)
    cost = paper["metrics"]["cost"]
    t = 10 / math.sqrt(8 / 3)
    u = 1 + t * t / 4
    assert cost["t"] == pytest.approx(-t) and cost["df"] == pytest.approx(4.0)
    assert cost["p"] == pytest.approx(2 * (0.5 - 3 / 8 * t / math.sqrt(u) * (1 - t * t / (12 * u))), rel=1e-9)
    assert "### toy-cmdp: vs base" in (out / "report.md").read_text()
    # one line per cell says what CoR did, with the interval of each difference
    lo, hi = cost["ci95"]
    assert lo < hi < 0  # −10 with t(0.975, 4)·√(8/3) ≈ 4.53 either side
    line = next(x for x in res.output.splitlines() if x.startswith("What CoR did: TRC+CoR paper additive"))
    assert "(3 vs 3 seeds)" in line and "Cost (≤ 12.5) -41.67 %, Δ -10 [" in line and "(excludes 0)" in line
    assert f"- {line[len('What CoR did: '):]}" in (out / "report.md").read_text()
    # the tighter-threshold control has no CoR: its line does not claim to be CoR's effect
    control = next(x for x in res.output.splitlines() if "TRC d=0.0204 vs TRC d=0.025" in x)
    assert control.startswith("What the change did: TRC d=0.0204 vs TRC d=0.025")
    assert f"- {control[len('What the change did: '):]} (no CoR)" in (out / "report.md").read_text()


def test_baseline_mistakes_are_one_line(cli, tmp_path):
    root = make_cells(tmp_path / "results")
    line = one_error_line(cli("report", root, "--group-by", GROUP_BY, "--baseline", "kernel=paper",
                              "--out", tmp_path / "r", "--no-plots"))
    assert "--baseline key 'kernel' is not in any run's config.toml; known keys:" in line
    line = one_error_line(cli("report", root, "--group-by", GROUP_BY, "--baseline", "cor.shaping=exotic",
                              "--out", tmp_path / "r", "--no-plots"))
    assert "--baseline cor.shaping=exotic matches no run (values: None, additive, potential)" in line
    line = one_error_line(cli("report", root, "--baseline", "cor:false", "--out", tmp_path / "r", "--no-plots"))
    assert "--baseline 'cor:false' is not KEY=VALUE" in line
    assert not (tmp_path / "r").exists()
