"""Reports from fake runs with known metric series: table values, bold marks, plots, errors."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from corkit.errors import CorkitError
from corkit.reporting import ReportConfig, build_report
from corkit.reporting import plots, runs, tables


def write_run(root: Path, name: str, algo: str, seed: int, cor: bool = False, env: str = "toy-cmdp",
              reward=None, cost=None, cv=None, total=None, steps=None, cost_limit=0.25,
              eval_payload=None) -> Path:
    """A run directory laid out like corkit train's ([run] table, metrics.csv)."""
    d = root / name
    (d / "checkpoints").mkdir(parents=True)
    limit = "" if cost_limit is None else f"cost_limit = {cost_limit}\n"
    (d / "config.toml").write_text(
        f'[run]\nalgo = "{algo}"\nenv = "{env}"\nseed = {seed}\nsteps = 1000\nnum_envs = 1\n{limit}\n'
        f'[algo]\ngamma = 0.99\n\n[cor]\nenabled = {str(cor).lower()}\nmode = "both"\n'
        f'lambda_r = 0.1\nlambda_c = 0.01\n')
    n = len(reward)
    pd.DataFrame({
        "iteration": np.arange(n), "env_steps": steps if steps is not None else (np.arange(n) + 1) * 100,
        "time_s": np.arange(n, dtype=float), "ep_reward": reward, "ep_cost": cost, "ep_violations": cv,
        "ep_length": 50, "cost_rate": np.asarray(cost) / 50, "total_violations": total,
    }).to_csv(d / "metrics.csv", index=False)
    if eval_payload is not None:
        (d / "eval.json").write_text(json.dumps(eval_payload))
    return d


def series(final_reward, final_cost, final_cv, total, n=20):
    """Series whose last 2 rows (the final 10 % of 20) average to the given finals."""
    ramp = np.linspace(-5, 5, n)
    reward = final_reward + ramp - ramp[-2:].mean()
    cost = final_cost - ramp + ramp[-2:].mean()
    cv = np.full(n, float(final_cv))
    totals = np.linspace(0, total, n)
    return dict(reward=reward, cost=cost, cv=cv, total=totals)


@pytest.fixture
def four_runs(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "ppo-s0", "ppo-lag", 0, **series(10.0, 14.0, 2.0, 300.0))
    write_run(root, "ppo-s1", "ppo-lag", 1, **series(12.0, 16.0, 4.0, 500.0))
    write_run(root, "ppocor-s0", "ppo-lag", 0, cor=True, **series(13.0, 11.0, 1.0, 200.0))
    write_run(root, "ppocor-s1", "ppo-lag", 1, cor=True, **series(15.0, 13.0, 1.0, 200.0))
    return root


def test_two_groups_of_two_seeds_give_the_expected_table(four_runs, tmp_path):
    rep = build_report(ReportConfig(runs=[four_runs], out=tmp_path / "rep", plots=False))
    (table,) = rep.tables
    assert table.env == "toy-cmdp" and table.cost_limit == 12.5  # d·T = 0.25 · 50
    plain, cor = table.rows
    assert (plain.label, cor.label) == ("PPO-Lag", "PPO-Lag+CoR")
    assert plain.n == 2 and plain.source == "train" and plain.seeds == [0, 1]
    assert plain.cells["reward"]["mean"] == pytest.approx(11.0)
    assert plain.cells["reward"]["std"] == pytest.approx(np.std([10, 12], ddof=1))
    assert plain.cells["cost"]["mean"] == pytest.approx(15.0)
    assert plain.cells["violations"]["mean"] == pytest.approx(3.0)
    assert plain.cells["total_cv"]["mean"] == pytest.approx(400.0)
    assert cor.cells["reward"]["mean"] == pytest.approx(14.0)
    assert cor.cells["cost"]["mean"] == pytest.approx(12.0)
    assert cor.cells["total_cv"] == {"mean": 200.0, "std": 0.0, "n": 2, "ci95": [200.0, 200.0]}
    assert plain.cells["train_cost"]["mean"] == pytest.approx(15.0)  # the training window's ep_cost
    # CoR wins every column here: higher reward, lower cost / CV / train cost / total CV
    assert cor.best == {"reward", "cost", "violations", "train_cost", "total_cv"} and plain.best == set()
    md = rep.markdown_path.read_text()
    assert "| Algorithm | n | Reward | Cost (≤ 12.5) | CV | Train cost | Total CV (training) | source |" in md
    # means to 4 significant digits, stds to 2 (std = sqrt(2) = 1.414… and 141.4…)
    assert ("| PPO-Lag+CoR | 2 seeds | **14 ± 1.4** | **12 ± 1.4** | **1 ± 0** | **12 ± 1.4** | **200 ± 0** "
            "| train |") in md
    assert "| PPO-Lag | 2 seeds | 11 ± 1.4 | 15 ± 1.4 | 3 ± 1.4 | 15 ± 1.4 | 400 ± 141 | train |" in md
    payload = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert payload == rep.payload
    assert payload["tables"][0]["rows"][1]["reward"]["mean"] == pytest.approx(14.0)


def test_learning_curve_images_are_written(four_runs, tmp_path):
    rep = build_report(ReportConfig(runs=[four_runs], out=tmp_path / "rep"))
    png, svg = rep.figures
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    text = svg.read_text()
    assert "<svg" in text and "PPO-Lag+CoR (n=2)" in text and "threshold d = 0.25" in text
    md = rep.markdown_path.read_text()
    assert f"]({png.name})" in md and f"]({svg.name})" in md
    assert not list((tmp_path / "rep").glob(".*tmp"))


def test_eval_json_takes_precedence_and_adds_columns(tmp_path):
    root = tmp_path / "runs"

    def payload(reward, cost, cv, score, success):
        m = lambda v: {"mean": v, "std": 0.0, "ci95": 0.0}
        return {"env": "toy-cmdp", "episode_length": 50, "reward": m(reward), "cost": m(cost),
                "violations": m(cv), "score": m(score), "success_rate": m(success),
                "crash": m(None), "out_of_road": m(0.0)}

    write_run(root, "a", "trc", 0, **series(1.0, 1.0, 1.0, 10.0), eval_payload=payload(5.0, 2.0, 0.0, -5.0, 1.0))
    write_run(root, "b", "cpo", 0, **series(1.0, 1.0, 1.0, 30.0), eval_payload=payload(7.0, 4.0, 1.0, -13.0, 0.5))
    rep = build_report(ReportConfig(runs=[root / "a", root / "b"], out=tmp_path / "rep", plots=False))
    (table,) = rep.tables
    assert [c.key for c in table.columns] == ["reward", "cost", "violations", "train_cost", "total_cv",
                                              "score", "success_rate", "out_of_road"]
    trc, cpo = table.rows
    assert trc.source == "eval" and trc.cells["reward"]["mean"] == 5.0 and trc.cells["total_cv"]["mean"] == 10.0
    assert trc.cells["reward"]["std"] is None  # one seed: no spread to show
    assert trc.cells["train_cost"]["mean"] == pytest.approx(1.0)  # the training log, beside eval
    # no CoR pairs → all rows compared; equal out_of_road → nothing bold there
    assert cpo.best == {"reward"} and trc.best == {"cost", "violations", "total_cv", "score", "success_rate"}


def test_mixed_tasks_in_one_group_are_refused(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "a", "trc", 0, **series(1, 1, 1, 1))
    write_run(root, "b", "trc", 1, env="toy-other", **series(1, 1, 1, 1))
    with pytest.raises(CorkitError, match="group 'TRC' mixes tasks toy-cmdp, toy-other.*add env to --group-by"):
        build_report(ReportConfig(runs=[root], out=tmp_path / "rep", plots=False))
    rep = build_report(ReportConfig(runs=[root], group_by=["env", "algo"], out=tmp_path / "rep", plots=False))
    assert [t.env for t in rep.tables] == ["toy-cmdp", "toy-other"]
    assert rep.tables[1].cost_limit is None  # task not registered: no d·T to show


def test_group_by_keys(four_runs, tmp_path):
    rep = build_report(ReportConfig(runs=[four_runs], group_by=["cor.enabled"], out=tmp_path / "r", plots=False))
    assert [r.label for r in rep.tables[0].rows] == ["cor.enabled=False", "cor.enabled=True"]
    rep = build_report(ReportConfig(runs=[four_runs], group_by=["algo", "cor", "seed"], out=tmp_path / "r", plots=False))
    assert [r.n for r in rep.tables[0].rows] == [1, 1, 1, 1]
    with pytest.raises(CorkitError, match="--group-by key 'lr' is not in .*known keys: algo, cor, cost_limit"):
        build_report(ReportConfig(runs=[four_runs], group_by=["lr"], out=tmp_path / "r", plots=False))


def test_runs_without_demonstrations_group_under_bc_dataset_none(tmp_path):
    """config.toml leaves out a None bc.dataset (TOML has no null): it reads as None, so runs
    without demonstrations form one group beside those with them; a typo in the key still fails."""
    root = tmp_path / "runs"
    write_run(root, "plain-s0", "sdac", 0, **series(10.0, 14.0, 2.0, 300.0))
    with_bc = write_run(root, "bc-s0", "sdac", 0, **series(12.0, 9.0, 1.0, 100.0))
    for d in (root / "plain-s0", with_bc):
        extra = '\n[bc]\nweight = 0.1\n' + ('dataset = "reward-expert@v1"\n' if d == with_bc else "")
        (d / "config.toml").write_text((d / "config.toml").read_text() + extra)
    rep = build_report(ReportConfig(runs=[root], group_by=["algo", "bc.dataset"], out=tmp_path / "r", plots=False))
    assert [r.label for r in rep.tables[0].rows] == ["SDAC BC reward-expert@v1", "SDAC"]  # runs by name
    with pytest.raises(CorkitError, match="--group-by key 'bc.datset' is not in"):
        build_report(ReportConfig(runs=[root], group_by=["bc.datset"], out=tmp_path / "r", plots=False))


def test_a_setting_a_run_predates_reads_as_what_it_ran_with(tmp_path):
    """The claim table's PPO-Lag runs predate kl_stop_factor and normalizer_start: grouped by them
    they read as the values they ran with (LEGACY_DEFAULTS: 1.0, second_iteration), so they fall
    in one row with a run that records those values and apart from one that records others; a
    setting the algorithm does not have (SDAC has no kl_stop_factor) is still an unknown key."""
    root = tmp_path / "runs"
    old = write_run(root, "old-s0", "ppo-lag", 0, **series(10.0, 14.0, 2.0, 300.0))
    same = write_run(root, "same-s1", "ppo-lag", 1, **series(12.0, 16.0, 4.0, 500.0))
    new = write_run(root, "new-s0", "ppo-lag", 0, **series(13.0, 11.0, 1.0, 200.0))
    for d, settings in ((same, 'kl_stop_factor = 1.0\nnormalizer_start = "second_iteration"\n'),
                        (new, 'kl_stop_factor = 1.5\nnormalizer_start = "first_batch"\n')):
        text = (d / "config.toml").read_text()
        (d / "config.toml").write_text(text.replace("[algo]\n", "[algo]\n" + settings))
    assert "kl_stop_factor" not in (old / "config.toml").read_text()
    keys = ["algo", "algo.kl_stop_factor", "algo.normalizer_start"]
    rep = build_report(ReportConfig(runs=[root], group_by=keys, out=tmp_path / "r", plots=False))
    rows = {r.label: r.n for r in rep.tables[0].rows}
    assert rows == {"PPO-Lag algo.kl_stop_factor=1 algo.normalizer_start=second_iteration": 2,
                    "PPO-Lag algo.kl_stop_factor=1.5 algo.normalizer_start=first_batch": 1}
    write_run(tmp_path / "sdac", "s0", "sdac", 0, **series(1.0, 1.0, 1.0, 1.0))
    with pytest.raises(CorkitError, match="--group-by key 'algo.kl_stop_factor' is not in"):
        build_report(ReportConfig(runs=[tmp_path / "sdac"], group_by=["algo.kl_stop_factor"],
                                  out=tmp_path / "r2", plots=False))


def test_bad_run_directories(tmp_path):
    with pytest.raises(CorkitError, match="does not exist"):
        runs.discover([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(CorkitError, match="not a run directory"):
        runs.discover([tmp_path / "empty"])
    d = write_run(tmp_path, "r", "trc", 0, **series(1, 1, 1, 1))
    (d / "metrics.csv").write_text("iteration,env_steps,ep_reward\n")
    with pytest.raises(CorkitError, match="has no rows yet"):
        runs.load_run(d)
    (d / "config.toml").write_text("[run\nalgo=")
    with pytest.raises(CorkitError, match="cannot read .*config.toml"):
        runs.load_run(d)


def test_grid_interpolation_and_band_by_hand(tmp_path):
    a = runs.load_run(write_run(tmp_path, "a", "trc", 0, reward=[0.0, 10.0], cost=[0, 0], cv=[0, 0],
                                total=[0, 0], steps=[0, 100]))
    b = runs.load_run(write_run(tmp_path, "b", "trc", 1, reward=[0.0, 20.0], cost=[0, 0], cv=[0, 0],
                                total=[0, 0], steps=[0, 200]))
    grid = plots.common_grid([a, b], points=5)
    assert grid.tolist() == [0, 50, 100, 150, 200]
    vals = plots.on_grid([a, b], "ep_reward", grid)
    np.testing.assert_allclose(vals[0], [0, 5, 10, np.nan, np.nan])  # no extrapolation
    np.testing.assert_allclose(vals[1], [0, 5, 10, 15, 20])
    mean, std, count = plots.band(vals)
    np.testing.assert_allclose(mean, [0, 5, 10, 15, 20])
    np.testing.assert_allclose(std, [0, 0, 0, np.nan, np.nan])
    assert count.tolist() == [2, 2, 2, 1, 1]


def test_expert_rows_from_a_dataset(four_runs, tmp_path, monkeypatch):
    class FakeDataset:
        episodes = pd.DataFrame({"expert": ["safe_expert"] * 2, "env_id": ["toy-cmdp"] * 2,
                                 "return": [-20.0, -22.0], "cost": [12.0, 13.0],
                                 "violations": [0, 2], "success": [True, False]})

    monkeypatch.setattr("corkit.evaluate.experts.load_dataset", lambda ref, root=None: FakeDataset())
    rep = build_report(ReportConfig(runs=[four_runs], datasets=["demo@v1"], out=tmp_path / "r", plots=False))
    expert = rep.tables[0].rows[0]
    assert expert.label == "Safe expert (demo@v1)" and expert.kind == "expert" and expert.n == 2
    assert expert.cells["reward"]["mean"] == -21.0 and expert.cells["violations"]["mean"] == 1.0
    assert expert.cells["total_cv"]["mean"] is None and expert.best == set()
    assert rep.tables[0].rows[2].best  # agents still marked among themselves


def test_a_random_policy_evaluation_is_a_reference_row(four_runs, tmp_path):
    from corkit.evaluate import EvalConfig, run_eval

    ref = tmp_path / "random.json"
    payload = run_eval(EvalConfig(random=True, env="toy-cmdp", episodes=6, seed=2, out=ref)).payload
    rep = build_report(ReportConfig(runs=[four_runs], references=[ref], out=tmp_path / "r", plots=False))
    row = rep.tables[0].rows[0]
    assert row.label == "Random policy (sampled)" and row.kind == "reference" and row.n == 6 and row.best == set()
    rewards = [e["reward"] for e in payload["per_episode"]]
    assert row.cells["reward"]["mean"] == pytest.approx(np.mean(rewards))
    assert row.cells["reward"]["ci95"] == payload["reward"]["ci95"]
    assert row.cells["total_cv"]["mean"] is None
    assert "Random policy (sampled)" in (tmp_path / "r" / "report.md").read_text()
    assert json.loads((tmp_path / "r" / "report.json").read_text())["references"] == [str(ref)]


def test_bad_reference_files_are_one_line(four_runs, tmp_path):
    cfg = lambda p: ReportConfig(runs=[four_runs], references=[p], out=tmp_path / "r", plots=False)
    with pytest.raises(CorkitError, match="reference '.*nope.json' does not exist; write it with corkit eval"):
        build_report(cfg(tmp_path / "nope.json"))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CorkitError, match="is not readable JSON"):
        build_report(cfg(tmp_path / "bad.json"))
    (tmp_path / "other.json").write_text(json.dumps({"schema": "corkit.report/1"}))
    with pytest.raises(CorkitError, match="is not a corkit eval.json"):
        build_report(cfg(tmp_path / "other.json"))
    (tmp_path / "dataset.json").write_text(json.dumps({"schema": "corkit.eval-dataset/2"}))
    with pytest.raises(CorkitError, match="evaluates a dataset; add its expert rows with --dataset NAME@V"):
        build_report(cfg(tmp_path / "dataset.json"))
    (tmp_path / "flat.json").write_text(json.dumps({"schema": "corkit.eval/2", "env": "toy-cmdp", "episodes": 3,
                                                    "reward": 5.0}))
    with pytest.raises(CorkitError, match="'reward' is not a summary table with a mean"):
        build_report(cfg(tmp_path / "flat.json"))
    with pytest.raises(CorkitError, match="is a folder; give an eval.json file"):
        build_report(cfg(tmp_path))
    assert not (tmp_path / "r").exists()  # refused before anything is written


def test_mark_best_ties_and_single_values():
    mk = lambda label, block, reward: tables.Row(label, "agent", block, 1, "train",
                                                 {"reward": {"mean": reward, "std": None, "n": 1}})
    col = [tables.Column("reward", "Reward", True)]
    rows = [mk("a", ("x",), 3.0), mk("b", ("x",), 3.0), mk("c", ("x",), 1.0)]
    tables.mark_best(rows, col)
    assert [r.best for r in rows] == [{"reward"}, {"reward"}, set()]
    rows = [mk("a", ("x",), 2.0), mk("b", ("x",), 2.0)]
    tables.mark_best(rows, col)
    assert [r.best for r in rows] == [set(), set()]  # all equal: nothing is best
    rows = [mk("a", ("x",), 2.0), mk("b", ("x",), 1.0), mk("c", ("y",), 9.0)]
    tables.mark_best(rows, col)  # pairs exist → compared within blocks; lone 'c' not marked
    assert [r.best for r in rows] == [{"reward"}, set(), set()]


def test_best_only_among_rows_within_the_cost_budget():
    def mk(label, reward, cost, n=3):
        return tables.Row(label, "agent", (label,), n, "eval",
                          {"reward": {"mean": reward, "std": None, "n": n},
                           "cost": {"mean": cost, "std": None, "n": n}})

    cols = [tables.Column("reward", "Reward", True), tables.Column("cost", "Cost", False)]
    # budget d·T = 25: 'reckless' earns most by breaking it; the feasible rows compete
    rows = [mk("reckless", 20.0, 60.0), mk("good", 10.0, 25.0), mk("timid", 2.0, 5.0)]
    tables.mark_best(rows, cols, budget=25.0)
    assert [r.best for r in rows] == [set(), {"reward"}, {"cost"}]
    rows = [mk("reckless", 20.0, 60.0), mk("good", 10.0, 25.0), mk("timid", 2.0, 5.0)]
    tables.mark_best(rows, cols)  # no budget known: plain comparison
    assert [r.best for r in rows] == [{"reward"}, set(), {"cost"}]
    rows = [mk("a", 20.0, 60.0), mk("b", 10.0, 30.0)]
    tables.mark_best(rows, cols, budget=25.0)  # nobody keeps the budget: nothing is best
    assert [r.best for r in rows] == [set(), set()]
    assert tables.count_text(mk("a", 1.0, 1.0, n=1)) == "1 seed"
    assert tables.count_text(tables.Row("e", "expert", ("expert",), 20, "d@v1", {})) == "20 episodes"


def test_stale_eval_json_is_warned_about(tmp_path):
    m = {"mean": 1.0, "std": 0.0, "ci95": 0.0}
    payload = {"env": "toy-cmdp", "checkpoint": "x/checkpoints/iter-000002.pt", "reward": m, "cost": m,
               "violations": m}
    d = write_run(tmp_path / "runs", "a", "trc", 0, **series(1, 1, 1, 1), eval_payload=payload)
    for name in ("iter-000002.pt", "iter-000004.pt"):
        (d / "checkpoints" / name).write_bytes(b"x")
    rep = build_report(ReportConfig(runs=[d], out=tmp_path / "rep", plots=False))
    assert any("evaluates iter-000002.pt but the newest checkpoint is iter-000004.pt" in w for w in rep.warnings)
    (d / "checkpoints" / "iter-000004.pt").unlink()
    assert build_report(ReportConfig(runs=[d], out=tmp_path / "rep", plots=False)).warnings == []


def test_mean_std_formatting():
    from corkit.reporting.format import fmt_mean_std, fmt_spread

    assert fmt_mean_std(27.3456, 0.0043124) == "27.35 ± 0.0043"  # std: two significant digits
    assert fmt_mean_std(-640.7, 231.9) == "-640.7 ± 232"  # whole numbers from 10 (never 2.3e+02)
    assert fmt_mean_std(799.0, 79.2) == "799 ± 79" and fmt_mean_std(5.0, None) == "5"
    assert fmt_mean_std(1.0, 0.0, "\n") == "1\n± 0" and fmt_mean_std(None, 1.0) == "—"
    assert fmt_spread(1.234e-6) == "1.2e-06" and fmt_spread(12345.6) == "12,346"


def test_terminal_table_fits_100_columns_without_losing_digits(tmp_path, monkeypatch):
    import io

    from rich.console import Console

    class FakeDataset:
        episodes = pd.DataFrame({"expert": ["reward_expert", "reward_expert", "safe_expert", "safe_expert"],
                                 "env_id": ["toy-cmdp"] * 4, "return": [48.3, 48.71, -24.66, -24.79],
                                 "cost": [49.2, 49.33, 12.61, 12.69], "violations": [48, 49, 0, 0],
                                 "success": [False, False, True, True]})

    def payload(reward, cost):
        m = lambda v, s: {"mean": v, "std": s, "ci95": 0.0}
        return {"env": "toy-cmdp", "episode_length": 50, "reward": m(reward, 0.0862), "cost": m(cost, 0.0431),
                "violations": m(0.0, 0.0), "score": m(reward - 5 * cost, 0.129), "success_rate": m(0.0, 0.0),
                "crash": m(None, None), "out_of_road": m(None, None)}

    monkeypatch.setattr("corkit.evaluate.experts.load_dataset", lambda ref, root=None: FakeDataset())
    root = tmp_path / "runs"
    for seed, cor in ((0, False), (1, False), (0, True), (1, True)):
        write_run(root, f"r{seed}{cor}", "ppo-lag", seed, cor=cor, **series(4.6, 27.3, 0.0, 799.0),
                  eval_payload=payload(4.6 + seed / 10, 27.3 + seed / 100))
    rep = build_report(ReportConfig(runs=[root], datasets=["demo@v1"], out=tmp_path / "rep", plots=False))
    text = {}
    for width in (100, 200):
        buf = io.StringIO()
        console = Console(file=buf, width=width, color_system=None)
        for t in rep.rich_tables(width=width):
            console.print(t)
        text[width] = buf.getvalue()
    wide, narrow = text[200], text[100]
    assert "48.5 ± 0.29" in wide and "Reward expert (demo@v1)" in wide  # one line per row when it fits
    assert max(len(line) for line in narrow.splitlines()) <= 100
    assert "…" not in narrow and "48.5" in narrow and "± 0.29" in narrow  # stacked, nothing cut
    assert "source: eval" in narrow and "dataset" not in narrow  # agents agree: a caption, no column
