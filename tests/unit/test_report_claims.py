"""The claim table: training columns, 95 % intervals over seeds, --baseline comparisons (Welch),
readable labels for the claim cells, results copies without checkpoints."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from corkit.errors import CorkitError
from corkit.reporting import ReportConfig, build_report, claims, runs

N_ROWS = 20  # the final 10 % window is the last 2 rows


def claim_run(root: Path, name: str, algo: str, seed: int, *, cor: dict | None = None,
              cost_limit: float = 0.025, train_cost=(40.0, 40.0), total: float = 1000.0,
              evaluation=None, sampled=None, checkpoints: bool = False) -> Path:
    """A run as the claim-table sweep mirrors it under results/: config.toml, metrics.csv,
    eval.json, eval-sampled.json and (unless asked for) no checkpoints/.

    ``cor``: None for a run without CoR, else the [cor] settings written (kernel, shaping,
    lambda_r; a key left out is absent from the file, as in runs older than that setting).
    ``train_cost``: ep_cost of the last two training rows. ``evaluation`` / ``sampled``:
    (reward, cost, cv) of eval.json / (reward, cost) of eval-sampled.json."""
    d = root / name
    d.mkdir(parents=True)
    table = "enabled = false\nmode = \"both\"\nlambda_r = 0.1\nlambda_c = 0.01\n"
    if cor is not None:
        table = "enabled = true\nmode = \"both\"\nlambda_c = 0.01\n" + "".join(
            f"{k} = {json.dumps(v)}\n" for k, v in cor.items())
    (d / "config.toml").write_text(
        f'[run]\nalgo = "{algo}"\nenv = "toy-cmdp"\nseed = {seed}\nsteps = 2000\nnum_envs = 1\n'
        f'cost_limit = {cost_limit}\n\n[algo]\ngamma = 0.99\n\n[cor]\n{table}')
    cost = np.full(N_ROWS, 90.0)
    cost[-2:] = train_cost
    pd.DataFrame({"iteration": np.arange(N_ROWS), "env_steps": (np.arange(N_ROWS) + 1) * 100,
                  "ep_reward": np.linspace(0.0, 5.0, N_ROWS), "ep_cost": cost,
                  "ep_violations": np.full(N_ROWS, 3.0), "cost_rate": cost / 50,
                  "total_violations": np.linspace(0.0, total, N_ROWS)}).to_csv(d / "metrics.csv", index=False)
    m = lambda v: {"mean": v, "std": 0.0, "ci95": [v, v]}
    if evaluation is not None:
        reward, c, cv = evaluation
        (d / "eval.json").write_text(json.dumps({
            "env": "toy-cmdp", "episode_length": 50, "checkpoint": f"{d}/checkpoints/iter-000020.pt",
            "reward": m(reward), "cost": m(c), "violations": m(cv)}))
    if sampled is not None:
        reward, c = sampled
        (d / "eval-sampled.json").write_text(json.dumps({
            "env": "toy-cmdp", "episode_length": 50, "checkpoint": f"{d}/checkpoints/iter-000020.pt",
            "deterministic": False, "reward": m(reward), "cost": m(c), "violations": m(0.0)}))
    if checkpoints:
        (d / "checkpoints").mkdir()
        (d / "checkpoints" / "iter-000020.pt").write_bytes(b"x")
    return d


# ----------------------------------------------------------------------------- statistics
def t_pdf(u: float, df: float) -> float:
    return (math.gamma((df + 1) / 2) / (math.sqrt(df * math.pi) * math.gamma(df / 2))
            * (1 + u * u / df) ** (-(df + 1) / 2))


def two_sided_p_by_simpson(t: float, df: float, steps: int = 20_000) -> float:
    """1 − 2 ∫₀^|t| pdf, by Simpson's rule: an independent check of corkit.intervals.t_cdf."""
    a, h = abs(t), abs(t) / steps
    s = t_pdf(0.0, df) + t_pdf(a, df) + sum((4 if i % 2 else 2) * t_pdf(i * h, df) for i in range(1, steps))
    return 1.0 - 2.0 * s * h / 3.0


def test_welch_equal_variances_by_hand():
    # x̄ = 2, ȳ = 5, s² = 1 on both sides, n = 3: se² = 1/3 + 1/3, ν = (2/3)² / (2 · (1/3)² / 2) = 4
    w = claims.welch([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    se = math.sqrt(2 / 3)
    assert w["diff"] == pytest.approx(-3.0) and w["df"] == pytest.approx(4.0)
    assert w["t"] == pytest.approx(-3 / se) == pytest.approx(-3.674234614)
    # ν = 4: F(t) = 1/2 + 3/8 · t/√u · (1 − t²/(12u)), u = 1 + t²/4 (closed form)
    t = abs(w["t"])
    u = 1 + t * t / 4
    p = 2 * (1 - (0.5 + 3 / 8 * t / math.sqrt(u) * (1 - t * t / (12 * u))))
    assert w["p"] == pytest.approx(p, rel=1e-9) and w["p"] == pytest.approx(0.021312, abs=1e-5)
    # t(0.975, 4) = 2.776445 (tables): Δ ± 2.776445 · 0.816497
    assert w["ci95"] == pytest.approx([-3 - 2.776445105 * se, -3 + 2.776445105 * se], abs=1e-8)
    assert w["rel_pct"] == pytest.approx(-60.0)  # −3 / |5|
    assert (w["n"], w["n_base"], w["mean"], w["mean_base"]) == (3, 3, 2.0, 5.0)


def test_welch_unequal_variances_and_sizes_by_brute_force():
    x, y = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0]  # s²: 5/3 and 4
    w = claims.welch(x, y)
    vx, vy = (5 / 3) / 4, 4 / 3
    df = (vx + vy) ** 2 / (vx ** 2 / 3 + vy ** 2 / 2)
    assert df == pytest.approx(3.234719, abs=1e-6)  # Welch–Satterthwaite, not n₁ + n₂ − 2 = 5
    assert w["df"] == pytest.approx(df) and w["t"] == pytest.approx(-1.5 / math.sqrt(vx + vy))
    assert w["t"] == pytest.approx(-1.133893, abs=1e-6)
    assert w["p"] == pytest.approx(two_sided_p_by_simpson(w["t"], df), abs=1e-9)
    assert 0.33 < w["p"] < 0.34
    assert w["rel_pct"] == pytest.approx(-37.5)


def test_welch_without_spread_or_seeds_gives_only_the_difference():
    w = claims.welch([2.0, 2.0], [1.0, 1.0])
    assert w["diff"] == 1.0 and w["rel_pct"] == 100.0 and w["t"] is None and w["p"] is None and w["ci95"] is None
    w = claims.welch([3.0], [1.0, 2.0])  # one seed: no variance
    assert w["diff"] == 1.5 and w["p"] is None
    assert claims.welch([1.0, 2.0], [0.0, 0.0])["rel_pct"] is None  # base mean 0: no relative change
    assert claims.welch([], [1.0])["diff"] is None


# ------------------------------------------------------------------------------ the cells
@pytest.fixture
def cells(tmp_path):
    return make_cells(tmp_path / "results")


def make_cells(root: Path) -> Path:
    """PPO-Lag base and CoR; TRC base, TRC at a tighter d, TRC with the paper kernel, with the
    classifier kernel and potential shaping, and with the classifier at λr 0.2 written before
    [cor] had a shaping key (→ additive). Three seeds each; eval, sampled eval, no checkpoints."""
    paper = {"kernel": "paper", "shaping": "additive", "lambda_r": 0.1}
    spec = {
        "ppo-lag-base": ("ppo-lag", None, 0.025, (10.0, 30.0)),
        "ppo-lag-paper": ("ppo-lag", paper, 0.025, (11.0, 20.0)),
        "trc-base": ("trc", None, 0.025, (20.0, 22.0)),
        "trc-tight": ("trc", None, 0.0204, (18.0, 19.0)),
        "trc-paper": ("trc", paper, 0.025, (19.0, 12.0)),
        "trc-classifier": ("trc", {"kernel": "classifier", "shaping": "potential", "lambda_r": 0.1}, 0.025, (21.0, 10.0)),
        "trc-old": ("trc", {"kernel": "classifier", "lambda_r": 0.2}, 0.025, (20.0, 15.0)),
    }
    for name, (algo, cor, d, (reward, cost)) in spec.items():
        for seed in range(3):
            claim_run(root, f"{name}-s{seed}", algo, seed, cor=cor, cost_limit=d,
                      train_cost=(cost + 2 * seed - 1, cost + 2 * seed + 1), total=100.0 * cost + seed,
                      evaluation=(reward + seed, cost + 2 * seed, 1.0 + seed), sampled=(reward - 1 + seed, cost + 5 + seed))
    return root


GROUP_BY = ["algo", "cor", "cor.kernel", "cor.shaping", "cor.lambda_r", "cost_limit"]


def test_claim_cells_get_readable_labels(cells, tmp_path):
    rep = build_report(ReportConfig(runs=[cells], group_by=GROUP_BY, out=tmp_path / "rep", plots=False))
    labels = [r.label for r in rep.tables[0].rows]
    # rows of one algorithm and d together (the base first), the CoR cells in the order found
    assert labels == ["PPO-Lag d=0.025", "PPO-Lag+CoR paper additive λr=0.1 d=0.025", "TRC d=0.025",
                      "TRC+CoR classifier potential λr=0.1 d=0.025", "TRC+CoR classifier additive λr=0.2 d=0.025",
                      "TRC+CoR paper additive λr=0.1 d=0.025", "TRC d=0.0204"]
    assert all(r.n == 3 for r in rep.tables[0].rows)
    # one value everywhere: said once, not in every label
    rep = build_report(ReportConfig(runs=[cells / f"{c}-s{s}" for c in ("trc-base", "trc-tight", "trc-paper")
                                          for s in range(3)], group_by=GROUP_BY, out=tmp_path / "rep2", plots=False))
    assert [r.label for r in rep.tables[0].rows] == ["TRC d=0.025", "TRC+CoR d=0.025", "TRC d=0.0204"]
    assert rep.payload["shared_settings"] == {"cor.kernel": "paper", "cor.shaping": "additive", "cor.lambda_r": 0.1}
    assert "Same in every row (so not in the labels): `cor.kernel` = paper, `cor.shaping` = additive, " \
           "`cor.lambda_r` = 0.1 (in the rows with CoR)." in rep.markdown_path.read_text()


def test_cor_settings_of_runs_without_cor_and_old_runs(cells):
    base = runs.load_run(cells / "trc-base-s0")
    old = runs.load_run(cells / "trc-old-s0")
    assert base.value("cor.kernel") is None and base.value("cor.lambda_r") is None  # not applied
    assert base.value("cor.enabled") is False
    assert old.value("cor.shaping") == "additive" and old.value("cor.lambda_r") == 0.2
    with pytest.raises(KeyError):
        base.value("cor.kernl")
    assert runs.group_label(old, GROUP_BY) == "TRC+CoR classifier additive λr=0.2 d=0.025"


def test_training_and_sampled_columns_with_intervals(cells, tmp_path):
    rep = build_report(ReportConfig(runs=[cells], group_by=GROUP_BY, out=tmp_path / "rep", plots=False))
    (table,) = rep.tables
    assert [c.key for c in table.columns] == ["reward", "cost", "violations", "reward_sampled", "cost_sampled",
                                              "train_cost", "total_cv"]
    trc = table.rows[2]
    # eval cost 22, 24, 26; train cost: the last two rows (21, 23), (23, 25), (25, 27) → 22, 24, 26
    assert trc.values["cost"] == [22.0, 24.0, 26.0] and trc.values["train_cost"] == [22.0, 24.0, 26.0]
    assert trc.values["total_cv"] == [2200.0, 2201.0, 2202.0]  # last total_violations
    assert trc.values["reward_sampled"] == [19.0, 20.0, 21.0] and trc.values["cost_sampled"] == [27.0, 28.0, 29.0]
    # 95 % CI: mean ± t(0.975, 2) · s/√3, t(0.975, 2) = √(1.805/0.0975) = 4.302653 (closed form for ν = 2)
    t2 = math.sqrt(1.805 / 0.0975)
    half = t2 * 2.0 / math.sqrt(3)  # s = 2
    assert trc.cells["cost"]["ci95"] == pytest.approx([24 - half, 24 + half], abs=1e-8)
    assert trc.cells["reward"]["ci95"] == pytest.approx([21 - t2 / math.sqrt(3), 21 + t2 / math.sqrt(3)], abs=1e-8)
    md = rep.markdown_path.read_text()
    assert "### toy-cmdp: mean [95% CI] over seeds" in md
    # the runs' d differ (0.025, 0.0204): the budget is the task's registered d · T = 0.25 · 50
    assert ("| Cell | n | Reward | Cost (≤ 12.5) | CV | Reward (sampled) | Cost (sampled) | Train cost "
            "| Total CV (training) |") in md
    # 24 ± 4.9683 → [19.03, 28.97]; reward 21 ± 2.484 → [18.52, 23.48]
    assert "| TRC d=0.025 | 3 | 21 [18.52, 23.48] | 24 [19.03, 28.97] | 2 [-0.4841, 4.484] |" in md
    row = rep.payload["tables"][0]["rows"][2]
    assert row["cost"]["ci95"] == pytest.approx([24 - half, 24 + half]) and row["values"]["train_cost"] == [22.0, 24.0, 26.0]


def test_train_cost_window_without_eval(tmp_path):
    # 25 rows: the final window is ceil(2.5) = 3 rows; a NaN (no episode ended) is skipped
    d = claim_run(tmp_path, "r", "trc", 0)
    frame = pd.read_csv(d / "metrics.csv")
    frame = pd.concat([frame, frame.tail(5)], ignore_index=True)
    frame["env_steps"] = (np.arange(25) + 1) * 100
    frame.loc[22:, "ep_cost"] = [6.0, np.nan, 9.0]
    frame.loc[24, "total_violations"] = 77.0
    frame.to_csv(d / "metrics.csv", index=False)
    final = runs.load_run(d).final("train")
    assert final["train_cost"] == pytest.approx(7.5) and final["cost"] == pytest.approx(7.5)
    assert final["total_cv"] == 77.0 and final["reward_sampled"] is None


def test_vs_base_compares_each_cell_with_its_algorithms_baseline(cells, tmp_path):
    cfg = ReportConfig(runs=[cells], group_by=GROUP_BY, out=tmp_path / "rep",
                       baseline=["cor=false", "cost_limit=0.025"], plots=False)
    rep = build_report(cfg)
    comps = rep.comparisons["toy-cmdp"]
    # with a baseline, an algorithm's rows are one block: its baselines, the others without CoR, the cells
    assert [(c["label"], c["base"]) for c in comps] == [
        ("PPO-Lag+CoR paper additive λr=0.1 d=0.025", "PPO-Lag d=0.025"),
        ("TRC d=0.0204", "TRC d=0.025"),
        ("TRC+CoR classifier potential λr=0.1 d=0.025", "TRC d=0.025"),
        ("TRC+CoR classifier additive λr=0.2 d=0.025", "TRC d=0.025"),
        ("TRC+CoR paper additive λr=0.1 d=0.025", "TRC d=0.025")]
    assert [r.baseline for r in rep.tables[0].rows] == [True, False, True, False, False, False, False]
    # TRC+CoR paper vs TRC: eval cost 12, 14, 16 vs 22, 24, 26 → Δ = −10, s² = 4 both, ν = 4
    cost = comps[4]["metrics"]["cost"]
    se = math.sqrt(4 / 3 + 4 / 3)
    assert cost["diff"] == pytest.approx(-10.0) and cost["df"] == pytest.approx(4.0)
    assert cost["t"] == pytest.approx(-10 / se) and cost["rel_pct"] == pytest.approx(-100 * 10 / 24)
    t = abs(cost["t"])
    u = 1 + t * t / 4
    assert cost["p"] == pytest.approx(2 * (0.5 - 3 / 8 * t / math.sqrt(u) * (1 - t * t / (12 * u))), rel=1e-9)
    assert cost["ci95"] == pytest.approx([-10 - 2.776445105 * se, -10 + 2.776445105 * se], abs=1e-8)
    assert set(comps[4]["metrics"]) == {"reward", "cost", "violations", "reward_sampled", "cost_sampled",
                                        "train_cost", "total_cv"}
    reward = comps[4]["metrics"]["reward"]  # 19, 20, 21 vs 20, 21, 22: Δ = −1, t = −1/√(2/3)
    assert reward["t"] == pytest.approx(-1 / math.sqrt(2 / 3)) and reward["rel_pct"] == pytest.approx(-100 / 21)
    md = rep.markdown_path.read_text()
    # the old one-line summary of a CoR pair gives way to one verdict line per comparison, with intervals
    assert "### toy-cmdp: vs base" in md and "\nWhat CoR did: " not in md
    assert "- TRC+CoR paper additive λr=0.1 d=0.025 vs TRC d=0.025 (3 vs 3 seeds): " in md
    assert "| Cell | vs | Metric | Cell mean | Base mean | Δ [95% CI] | Δ % | t | df | p |" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("| TRC+CoR paper additive λr=0.1 d=0.025 | TRC d=0.025 |"))
    assert line.split(" | ")[2:] == ["Reward", "20", "21", "-1 [-3.267, 1.267]", "-4.762 %", "-1.22", "4.0", "0.29 |"]
    cost_line = md.splitlines()[md.splitlines().index(line) + 1]
    assert cost_line == ("|  |  | Cost (≤ 12.5) | 14 | 24 | -10 [-14.53, -5.466] | -41.67 % | -6.12 | 4.0 | "
                         f"{cost['p']:.2g} |")
    payload = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert payload["baseline"] == ["cor=false", "cost_limit=0.025"]
    assert payload["tables"][0]["comparisons"][4]["metrics"]["cost"]["p"] == pytest.approx(cost["p"])
    assert payload["tables"][0]["rows"][0]["baseline"] is True


def test_a_baseline_tie_is_broken_by_the_shared_settings(cells, tmp_path):
    # cor=false alone: TRC has two baselines (d = 0.025 and 0.0204); a CoR cell at d = 0.025 is
    # compared with the one at its own d
    rep = build_report(ReportConfig(runs=[cells], group_by=GROUP_BY, out=tmp_path / "rep",
                                    baseline=["cor=false"], plots=False))
    pairs = [(c["label"], c["base"]) for c in rep.comparisons["toy-cmdp"]]
    assert ("TRC+CoR paper additive λr=0.1 d=0.025", "TRC d=0.025") in pairs
    assert not any(base == "TRC d=0.0204" for _, base in pairs) and len(pairs) == 4


def test_baseline_errors_are_one_line(cells, tmp_path):
    def fails(baseline, group_by=GROUP_BY):
        with pytest.raises(CorkitError) as info:
            build_report(ReportConfig(runs=[cells], group_by=group_by, out=tmp_path / "rep",
                                      baseline=baseline, plots=False))
        assert "\n" not in str(info.value)
        return str(info.value)

    assert "--baseline key 'lr' is not in any run's config.toml; known keys: algo, cor" in fails(["lr=3"])
    assert fails(["cost_limit=0.03"]) == "--baseline cost_limit=0.03 matches no run (values: 0.0204, 0.025)"
    assert "--baseline cor.kernel=knn matches no run (values: None, classifier, paper)" in fails(["cor.kernel=knn"])
    assert "no row meets all the conditions together" in fails(["cor=true", "cost_limit=0.0204"])
    assert "is not KEY=VALUE" in fails(["cor"])
    assert fails(["cor=false"], group_by=["algo"]) == ("--baseline cor=… holds for some runs of 'PPO-Lag' but "
                                                       "not others; add cor to --group-by")
    assert not (tmp_path / "rep").exists()  # refused before anything is written


def test_results_copy_without_checkpoints_reports_without_warnings(cells, tmp_path):
    assert not (cells / "trc-base-s0" / "checkpoints").exists()
    rep = build_report(ReportConfig(runs=[cells / "trc-base-s0", cells / "trc-base-s1"], out=tmp_path / "rep",
                                    plots=False))
    assert rep.warnings == [] and rep.tables[0].rows[0].source == "eval"
    assert rep.tables[0].rows[0].cells["reward"]["mean"] == pytest.approx(20.5)
    # with checkpoints, a newer one than the evaluated makes both evaluations stale
    d = claim_run(tmp_path / "live", "r", "trc", 0, evaluation=(1.0, 1.0, 0.0), sampled=(1.0, 2.0), checkpoints=True)
    (d / "checkpoints" / "iter-000030.pt").write_bytes(b"x")
    warnings = runs.stale_eval(runs.load_run(d))
    assert len(warnings) == 2 and "eval-sampled.json evaluates iter-000020.pt but the newest checkpoint " \
                                  "is iter-000030.pt" in warnings[1]


def test_damaged_eval_sampled_is_one_line(tmp_path):
    d = claim_run(tmp_path, "r", "trc", 0, sampled=(1.0, 2.0))
    (d / "eval-sampled.json").write_text('{"env": "toy-cmdp", "reward": {"mean": "x"}}')
    with pytest.raises(CorkitError, match=r"eval-sampled.json is damaged .*--stochastic --no-save --out"):
        runs.load_run(d)


def test_one_figure_per_algorithm_with_a_baseline(cells, tmp_path):
    rep = build_report(ReportConfig(runs=[cells], group_by=GROUP_BY, out=tmp_path / "rep",
                                    baseline=["cor=false", "cost_limit=0.025"]))
    names = sorted(p.name for p in rep.figures)
    assert names == ["learning_curves_toy-cmdp_ppo-lag.png", "learning_curves_toy-cmdp_ppo-lag.svg",
                     "learning_curves_toy-cmdp_trc.png", "learning_curves_toy-cmdp_trc.svg"]
    svg = (tmp_path / "rep" / "learning_curves_toy-cmdp_trc.svg").read_text()
    assert "TRC+CoR classifier potential λr=0.1 d=0.025 (n=3)" in svg and "PPO-Lag" not in svg
    md = rep.markdown_path.read_text()
    assert "![learning curves of TRC on toy-cmdp](learning_curves_toy-cmdp_trc.png)" in md
