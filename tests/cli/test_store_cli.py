"""`corkit store build|show`, `corkit fit` and `corkit bench cor` through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _dataset(root, name, shift, n, env_id="toy-cmdp", dim=3, seed=0):
    from corkit.datasets import open_catalog
    from corkit.datasets.lerobot import Episode

    rng = np.random.default_rng(seed)
    with open_catalog(root).writer(name, env_id=env_id, obs_dim=dim, act_dim=1, fps=10) as w:
        for i in range(n):
            L = 25
            w.add_episode(Episode(
                states=rng.normal(shift, 1.0, (L, dim)).astype(np.float32),
                actions=rng.normal(0, 1, (L, 1)).astype(np.float32),
                rewards=np.full(L, float(i), np.float32), costs=np.zeros(L, np.float32),
                violations=np.zeros(L, np.int64), final_state=np.zeros(dim, np.float32),
                terminated=False, truncated=True, success=i % 2 == 0, expert="reward_expert",
                env_id=env_id))


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "datasets"
    _dataset(r, "rew", 0.8, 4, seed=1)
    _dataset(r, "safe", -0.8, 4, seed=2)
    return r


def _json(res):
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)  # warnings go to stderr


def _one_error_line(res, text):
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and text in lines[0], res.output
    assert "Traceback" not in res.output


def test_build_show_fit(cli, tmp_path, root):
    out = tmp_path / "stores" / "s"
    res = cli("store", "build", "--reward", "rew@v1", "--safe", "safe@v1", "--out", out, "--root", root,
              "--filter", "success")
    assert res.exit_code == 0, res.output
    assert "corkit fit --store" in res.output and "rew@v1" in res.output
    res = cli("store", "show", out, "--json")
    assert res.exit_code == 0, res.output
    info = _json(res)
    assert info["sets"]["reward"]["states"] == 50 and info["sets"]["reward"]["episodes"] == 2
    assert info["sets"]["safe"]["filters"] == ["success"] and info["fitted"] is False
    res = cli("fit", "--store", out, "--json")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("{")  # pipeable: the progress bar leaves no blank line
    rep = _json(res)
    import corkit.store

    st = corkit.store.open(out)
    A, B = np.asarray(st.reward_states, np.float64), np.asarray(st.safe_states, np.float64)
    assert rep["schema"] == "corkit-fit/2" and rep["kernel"]["name"] == "paper"
    assert [s["kernel"] for s in rep["separation"]] == ["paper"]
    assert rep["holdout"]["split"]["reward"]["held_out_episodes"] == 1  # 2 episodes kept
    assert rep["msd_reward"] == pytest.approx(((A - A.mean(0)) ** 2).sum(1).mean(), rel=1e-12)
    assert rep["msd_safe"] == pytest.approx(((B - B.mean(0)) ** 2).sum(1).mean(), rel=1e-12)
    assert rep["separated"] == rep["separation"][0]["separated"] and rep["alpha"] == 3.0
    res = cli("fit", "--store", out, "--alpha", "2", "--normalize", "standard")
    assert res.exit_code == 0, res.output
    assert "held-out AUC" in res.output and "normalize standard" in res.output and "q25" in res.output
    res = cli("store", "show", out, "--verify")
    assert res.exit_code == 0 and "all files match" in res.output and "CoR statistics" in res.output
    assert "(from fit) CoR separation" in res.output
    res = cli("fit", "--store", out, "--kernel", "knn", "--k", "5", "--json")
    assert res.exit_code == 0, res.output
    rep = _json(res)
    shown = _json(cli("store", "show", out, "--json"))
    assert shown["stats"]["kernel"] == rep["kernel"] and shown["stats"]["diagnostics"] == rep
    assert "knn, K 5, flat index" in cli("store", "show", out).output


def test_build_with_fit_flag(cli, tmp_path, root):
    res = cli("store", "build", "--reward", "rew@v1", "--safe", "safe@v1", "--out", tmp_path / "s",
              "--root", root, "--fit", "--json")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("{")
    out = _json(res)
    assert out["fitted"] is True and out["fit"]["kernel"]["name"] == "paper"
    assert out["stats"]["diagnostics"] == out["fit"]
    res = cli("store", "build", "--reward", "rew@v1", "--safe", "safe@v1", "--out", tmp_path / "s2",
              "--root", root, "--fit")
    assert res.exit_code == 0, res.output
    assert res.output.count("own side of 0.5") == 1  # the fresh diagnostics, printed once
    assert res.output.count("CoR separation on held-out episodes") == 1


def test_build_errors_are_one_line(cli, tmp_path, root):
    _dataset(root, "other", 0.0, 2, env_id="point-goal")
    out = tmp_path / "s"
    base = ["store", "build", "--out", out, "--root", root]
    _one_error_line(cli(*base, "--reward", "nope@v1", "--safe", "safe@v1"), "unknown dataset 'nope'")
    _one_error_line(cli(*base, "--reward", "rew@v1", "--safe", "other@v1"), "has env 'point-goal'")
    _one_error_line(cli(*base, "--reward", "rew@v1", "--safe", "safe@v1", "--filter", "min-return=99"),
                    "the reward set is empty after filters min-return=99 (rew@v1: 0/4")
    _one_error_line(cli(*base, "--reward", "rew@v1", "--safe", "safe@v1", "--filter", "fastest"),
                    "unknown filter 'fastest'")
    assert not out.exists()
    (tmp_path / "afile").write_text("x")
    _one_error_line(cli("store", "build", "--out", tmp_path / "afile" / "s", "--root", root, "--reward",
                        "rew@v1", "--safe", "safe@v1"), "afile is a file; choose another --out")
    assert cli(*base, "--reward", "rew@v1", "--safe", "safe@v1").exit_code == 0
    _one_error_line(cli(*base, "--reward", "rew@v1", "--safe", "safe@v1"), "pass --force")


def test_fit_and_show_errors_are_one_line(cli, tmp_path, root):
    _one_error_line(cli("fit", "--store", tmp_path / "none"), "no store at")
    _one_error_line(cli("store", "show", tmp_path / "none"), "no store at")
    out = tmp_path / "s"
    assert cli("store", "build", "--reward", "rew@v1", "--safe", "safe@v1", "--out", out,
               "--root", root).exit_code == 0
    _one_error_line(cli("fit", "--store", out, "--normalize", "minmax"), "unknown --normalize 'minmax'")
    _one_error_line(cli("fit", "--store", out, "--alpha", "-1"), "alpha must be a finite number > 0")
    _one_error_line(cli("fit", "--store", out, "--kernel", "gp"),
                    "unknown --kernel 'gp'; known kernels: paper, knn, classifier")
    _one_error_line(cli("fit", "--store", out, "--kernel", "knn", "--k", "0"), "--k must be an integer >= 1, got 0")
    _one_error_line(cli("fit", "--store", out, "--kernel", "knn", "--k", "101"),
                    "--k 101 is above the size of the reward set (100 states); choose 1 <= K <= 100")
    _one_error_line(cli("fit", "--store", out, "--kernel", "knn", "--index", "lsh"), "unknown --index 'lsh'")
    _one_error_line(cli("fit", "--store", out, "--kernel", "classifier", "--hidden", "a,b"), "--hidden must be")
    _one_error_line(cli("fit", "--store", out, "--holdout", "1"), "--holdout must be between 0 and 1")
    assert not (out / "stats.json").exists()
    assert cli("fit", "--store", out, "--kernel", "knn", "--k", "3").exit_code == 0
    index = next(out.glob("knn-reward-*.faiss"))
    index.write_bytes(index.read_bytes()[:64])
    _one_error_line(cli("store", "show", out), "(knn kernel) has 64 bytes")
    f = out / "safe_states.npy"
    f.write_bytes(f.read_bytes()[:-8])
    _one_error_line(cli("store", "show", out), "safe_states.npy has")


def test_fit_warns_when_sets_do_not_separate(cli, tmp_path, root):
    _dataset(root, "same-a", 0.0, 3, seed=5)
    _dataset(root, "same-b", 0.0, 3, seed=5)
    out = tmp_path / "same"
    assert cli("store", "build", "--reward", "same-a@v1", "--safe", "same-b@v1", "--out", out,
               "--root", root).exit_code == 0
    res = cli("fit", "--store", out)
    assert res.exit_code == 0 and "do not separate under the paper kernel" in res.output
    res = cli("fit", "--store", out, "--json")
    assert res.exit_code == 0 and res.stdout.startswith("{")
    assert _json(res)["warning"].startswith("the reward and safe sets do not separate")


def test_bench_cor_small(cli):
    res = cli("bench", "cor", "--states", "20000", "--expert", "2000", "--dim", "8", "--brute", "4",
              "--repeats", "1", "--no-ppo", "--json")
    r = _json(res)
    assert r["kernel"] == "paper" and r["max_rel_err_vs_brute"] < 1e-5
    for key in ("states_per_s", "copy_states_per_s", "ratio_vs_copy", "speedup_vs_brute", "torch_states_per_s"):
        assert r[key] > 0
    assert r["speedup_vs_brute"] > 1 and r["ppo_lag"] is None


def test_bench_cor_knn_table_and_errors(cli):
    res = cli("bench", "cor", "--kernel", "knn", "--index", "ivf", "--states", "300", "--expert", "1500",
              "--dim", "6", "--brute", "4", "--repeats", "1", "--no-ppo")
    assert res.exit_code == 0, res.output
    assert "numpy brute force" in res.output and "recall@K" in res.output and "ivf index" in res.output
    _one_error_line(cli("bench", "cor", "--kernel", "annoy", "--no-ppo"), "known kernels: paper, knn, classifier")
    _one_error_line(cli("bench", "cor", "--data", "uniform", "--no-ppo", "--expert", "10"), "unknown --data 'uniform'")
