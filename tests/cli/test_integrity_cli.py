"""Issue 19 as a user meets it: corrupt data refused, damaged datasets listed, --set probes,
no debris after a refused command, provenance, help text, and a full disk — all through the CLI."""

from __future__ import annotations

import errno
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from corkit import fsio
from corkit.envs import EnvSpec, registry
from cli_helpers import json_output, one_error_line

TINY = ["--set", "n_steps=50", "--set", "hidden_sizes=[8]", "--set", "value_epochs=1",
        "--no-tensorboard", "--threads", "1"]


def collect(cli, root, name, expert="reward", controller="greedy", n=3, seed=0):
    res = cli("collect", "--expert", expert, "--env", "toy-cmdp", "--controller", controller, "-n", n,
              "--dataset", name, "--root", root, "--seed", seed, "--json")
    return json_output(res)


def flip(path: Path, offset: int, mask: int = 0xFF) -> None:
    os.chmod(path, 0o644)
    raw = bytearray(path.read_bytes())
    raw[offset] ^= mask
    path.write_bytes(bytes(raw))


def toy_store(path: Path, env_id: str = "toy-cmdp", fitted: bool = True) -> Path:
    from corkit import store as store_mod

    rng = np.random.default_rng(0)

    def source(name, centre):
        eps = [(rng.normal(centre, 0.3, size=(20, 2)), rng.uniform(-1, 1, size=(20, 1))) for _ in range(3)]
        return store_mod.array_source(f"{name}@v1", eps, env_id=env_id, kind=f"{name}_expert")

    store_mod.write_store(path, [source("reward", 0.8)], [source("safe", -0.5)])
    if fitted:
        store_mod.fit_store(store_mod.FitConfig(store=path))
    return path


# -------------------------------------------------------------------------- 1, 2: corrupt data
def test_store_build_refuses_a_corrupt_source_and_list_show_mark_it(cli, tmp_path):
    root = tmp_path / "datasets"
    collect(cli, root, "fast")
    collect(cli, root, "slow", expert="safe", controller="cautious")
    data = root / "fast" / "v1" / "data" / "chunk-000" / "file-000.parquet"
    size = data.stat().st_size
    for k in range(4):  # the probe: 4 flipped bytes inside the frames
        flip(data, size // 2 + k)
    line = one_error_line(cli("store", "build", "--reward", "fast@v1", "--safe", "slow@v1", "--root", root,
                              "--out", tmp_path / "stores" / "s"))
    assert "fast@v1: file data/chunk-000/file-000.parquet is corrupt" in line
    assert not (tmp_path / "stores").exists()  # no store, not even its parent folder
    line = one_error_line(cli("datasets", "show", "fast@v1", "--root", root))
    assert "data/chunk-000/file-000.parquet is corrupt" in line
    res = cli("datasets", "list", "--root", root, "--json")
    rows = {r["ref"]: r for r in json.loads(res.output)}
    assert res.exit_code == 0 and set(rows) == {"fast@v1", "slow@v1"}
    assert rows["fast@v1"]["ok"] is False and rows["fast@v1"]["episodes"] is None
    assert "is corrupt" in rows["fast@v1"]["problem"]
    assert rows["slow@v1"]["ok"] is True and rows["slow@v1"]["episodes"] == 3
    table = cli("datasets", "list", "--root", root)
    assert table.exit_code == 0 and "damaged" in table.output and "slow@v1" in table.output


def test_a_truncated_info_json_hides_no_other_dataset(cli, tmp_path):
    root = tmp_path / "datasets"
    collect(cli, root, "a")
    collect(cli, root, "b", expert="safe", controller="cautious")
    info = root / "a" / "v1" / "meta" / "info.json"
    os.chmod(info, 0o644)
    info.write_bytes(info.read_bytes()[:100])
    res = cli("datasets", "list", "--root", root)
    assert res.exit_code == 0 and "b@v1" in res.output and "damaged" in res.output
    assert "meta/info.json is truncated" in res.output
    line = one_error_line(cli("datasets", "validate", "a", "--root", root))
    assert re.search(r"a@v1 is invalid: file meta/info.json is truncated or changed \(size 100, expected \d+\)", line)
    assert json_output(cli("datasets", "validate", "b", "--root", root, "--json"))["ok"] is True
    info.unlink()  # gone entirely: still listed as damaged, never skipped
    res = cli("datasets", "list", "--root", root, "--json")
    assert [r["ok"] for r in json.loads(res.output)] == [False, True]


# ------------------------------------------------------------------------------ 3: --set probes
@pytest.mark.parametrize("probe,message", [
    ("n_steps=abc", "--set n_steps='abc': expected an integer"),
    ("gamma=abc", "--set gamma='abc': expected a number"),
    ("hidden_sizes=[64", "--set hidden_sizes='[64': expected a list"),
    ("gamma=nan", "--set gamma=nan: expected a finite number"),
    ("n_steps=-5", "--set n_steps=-5 is out of range: it must lie in [1, inf)"),
    ("normalize_obs=maybe", "--set normalize_obs='maybe': expected true or false"),
    ("hidden_sizes=[true]", "--set hidden_sizes must be a list of positive integers"),
    ("gamma=1.5", "--set gamma=1.5 is out of range"),
    ("multiplier_init=0", "--set multiplier_init=0.0 is out of range: it must lie in (0, inf)"),
])
def test_set_probes_are_one_line_before_anything_is_written(cli, tmp_path, probe, message):
    out = tmp_path / "runs" / "probe"
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--set", probe,
              "--out", out, *TINY[6:])
    line = one_error_line(res)
    assert res.output.startswith("error:")  # no blank line from a progress bar above it
    assert message in line
    assert not (tmp_path / "runs").exists()


# ------------------------------------------------------------------------------- 4: no debris
def test_train_with_an_unfitted_store_leaves_no_run_directory(cli, tmp_path):
    store = toy_store(tmp_path / "stores" / "raw", fitted=False)
    out = tmp_path / "runs" / "cor"
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--store", store, "--out", out, *TINY))
    assert f"store '{store}' has no CoR statistics yet; run `corkit fit --store {store}`" in line
    assert not (tmp_path / "runs").exists()
    # and the same --out then trains (nothing left that would be refused)
    from corkit.store import FitConfig, fit_store

    fit_store(FitConfig(store=store))
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor", "--store", store,
              "--out", out, "--json", *TINY)
    assert json_output(res)["iteration"] == 2


class NanToy:
    """toy-cmdp whose reward turns NaN from the 30th step summed over its instances (inside the
    first rollout, however many envs share it)."""

    steps = 0

    def __new__(cls, **kw):
        from corkit.envs.toy import ToyCMDP

        class _Nan(ToyCMDP):
            def step(self, action):
                obs, r, term, trunc, info = super().step(action)
                NanToy.steps += 1
                return obs, (float("nan") if NanToy.steps >= 30 else r), term, trunc, info

        return _Nan(**kw)


def test_a_new_run_that_fails_before_its_first_checkpoint_leaves_nothing(cli, tmp_path, monkeypatch):
    monkeypatch.setitem(registry._REGISTRY, "toy-nan", EnvSpec(
        id="toy-nan", entry_point=NanToy, obs_dim=2, act_dim=1, cost_threshold=0.25,
        max_episode_steps=50, source="test", family="toy"))
    out = tmp_path / "runs" / "nan"
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-nan", "--steps", "100",
                              "--out", out, *TINY))
    assert "non-finite rewards in the rollout of iteration 1" in line
    assert not (tmp_path / "runs").exists()
    # into an existing folder: only what the run added goes
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-nan", "--steps", "100", "--out", out, *TINY))
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_refused_writers_leave_no_output(cli, tmp_path):
    root = tmp_path / "datasets"
    # collect with an unknown controller: no dataset folder, no root
    one_error_line(cli("collect", "--expert", "reward", "--env", "toy-cmdp", "--controller", "nope", "-n", 1,
                       "--dataset", "x", "--root", root))
    assert not root.exists()
    collect(cli, root, "a")
    collect(cli, root, "b", expert="safe", controller="cautious")
    # eval with a bad --out, report of a missing run, export to a folder: nothing written
    one_error_line(cli("eval", "--dataset", "a@v1", "--datasets-root", root, "--out", tmp_path))
    one_error_line(cli("report", tmp_path / "nope", "--out", tmp_path / "rep"))
    assert not (tmp_path / "rep").exists()
    (tmp_path / "h5").mkdir()
    one_error_line(cli("datasets", "export", "a", "--root", root, "-o", tmp_path / "h5"))
    assert list((tmp_path / "h5").iterdir()) == []
    # store build whose safe set is emptied by a filter: no store, no stores/ folder
    one_error_line(cli("store", "build", "--reward", "a@v1", "--safe", "b@v1", "--root", root,
                       "--safe-filter", "min-return=1e9", "--out", tmp_path / "stores" / "s"))
    assert not (tmp_path / "stores").exists()


# ------------------------------------------------------------------------------- 5: provenance
def test_a_store_of_another_task_is_refused_unless_allowed(cli, tmp_path, monkeypatch):
    monkeypatch.setitem(registry._REGISTRY, "toy-twin", EnvSpec(
        id="toy-twin", entry_point="corkit.envs.toy:ToyCMDP", obs_dim=2, act_dim=1, cost_threshold=0.25,
        max_episode_steps=50, source="test", family="toy"))
    store = toy_store(tmp_path / "stores" / "twin", env_id="toy-twin")
    out = tmp_path / "runs" / "r"
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--store", store, "--out", out, *TINY))
    assert (f"store '{store}' was built from demonstrations of 'toy-twin', not 'toy-cmdp'" in line
            and "--allow-other-task-store" in line)
    assert not out.exists()
    res = cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor", "--store", store,
              "--allow-other-task-store", "--out", out, "--json", *TINY)
    assert json_output(res)["iteration"] == 2
    assert "allow_other_task_store = true" in (out / "config.toml").read_text()
    res = cli("train", "--resume", out, "--steps", "150", "--json")  # the override is recorded
    assert json_output(res)["iteration"] == 3
    assert "--allow-other-task-store is only used with --cor" in one_error_line(
        cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--allow-other-task-store"))


def test_train_re_hashes_the_store_a_sampled_fingerprint_would_miss(cli, tmp_path):
    import corkit.store
    from corkit.store import FitConfig, array_source, fit_store, layout, write_store

    rng = np.random.default_rng(1)
    big = [(rng.normal(0.5, 0.3, (20_000, 2)), rng.uniform(-1, 1, (20_000, 1))) for _ in range(2)]
    small = [(rng.normal(-0.5, 0.3, (50, 2)), rng.uniform(-1, 1, (50, 1)))]
    store = tmp_path / "stores" / "big"
    write_store(store, [array_source("r@v1", big, env_id="toy-cmdp")], [array_source("s@v1", small, env_id="toy-cmdp")])
    fit_store(FitConfig(store=store))
    matrix = store / "reward_states.npy"  # 320 kB of rows: sampled, not fully hashed, on a plain open
    size = matrix.stat().st_size
    assert size > 2 * layout._EDGE + layout._BLOCKS * layout._BLOCK
    step = (size - 2 * layout._EDGE) // (layout._BLOCKS + 1)
    flip(matrix, layout._EDGE + step // 2)  # between two sampled blocks
    corkit.store.open(store)  # the cheap open does not see it …
    line = one_error_line(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--cor",
                              "--store", store, "--out", tmp_path / "runs" / "r", *TINY))
    assert "reward_states.npy does not match its manifest hash" in line  # … training does
    assert not (tmp_path / "runs").exists()


def test_an_unknown_key_in_the_pipeline_table_is_refused(cli, tmp_path):
    spec = tmp_path / "p.toml"
    spec.write_text('[pipeline]\nname = "p"\nscales = ["steps"]\n\n[stages.a]\ncommand = "envs list"\n')
    line = one_error_line(cli("pipeline", "show", spec))
    assert "unknown key(s) scales in the pipeline table; known: name, root, scale" in line
    spec.write_text('[pipeline]\nscale = "steps"\n\n[stages.a]\ncommand = "envs list"\n')
    assert "pipeline key 'scale' must be a list of option names" in one_error_line(cli("pipeline", "show", spec))


# ------------------------------------------------------------------------------- 7: first hour
def test_help_shows_flags_without_a_value_type(cli):
    res = cli("train", "--help", env={"COLUMNS": "200"})
    assert res.exit_code == 0
    lines = {ln.split()[1]: ln for ln in res.output.splitlines() if ln.startswith("│ --")}
    assert "<bool>" not in res.output
    assert "<int>" in lines["--steps"] and "<str>" in lines["--algo"]  # options with values keep theirs
    assert "--cor" in lines and "--help" in lines
    assert "E_D[log π(a|s)]" in res.output  # help text with brackets is not eaten as markup
    assert "<bool>" not in cli("datasets", "list", "--help", env={"COLUMNS": "200"}).output
    assert "<bool>" not in cli("--help", env={"COLUMNS": "200"}).output


def test_collect_without_a_source_names_the_controllers(cli, tmp_path):
    line = one_error_line(cli("collect", "--expert", "reward", "--env", "point-goal1", "-n", 1, "--dataset", "x",
                              "--root", tmp_path))
    assert "--controller NAME (cautious or greedy for point-goal1)" in line and "--policy" in line


def test_an_empty_listing_points_at_the_pipeline_datasets(cli, tmp_path, monkeypatch):
    collect(cli, tmp_path / ".corkit" / "quickstart" / "datasets", "reward-expert")
    monkeypatch.chdir(tmp_path)
    res = cli("datasets", "list")
    assert res.exit_code == 0 and "no datasets in datasets" in res.output
    assert "datasets found in .corkit/quickstart/datasets: `corkit datasets list --root " \
           ".corkit/quickstart/datasets`" in res.output.replace("\n", "")


def test_a_pipeline_run_ends_saying_where_its_datasets_are(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(
        '[pipeline]\nname = "p"\nroot = ".corkit/p"\n\n[stages.demos]\ncommand = "collect"\n'
        'expert = "reward"\nenv = "toy-cmdp"\ncontroller = "greedy"\nepisodes = 1\ndataset = "r"\n'
        'root = "${root}/datasets"\n')
    res = cli("pipeline", "run", "p.toml")
    assert res.exit_code == 0, res.output
    assert res.output.strip().splitlines()[-1] == \
        "datasets: .corkit/p/datasets (`corkit datasets list --root .corkit/p/datasets`)"


def test_datasets_show_says_cv(cli, tmp_path):
    collect(cli, tmp_path, "a")
    res = cli("datasets", "show", "a", "--root", tmp_path, env={"COLUMNS": "200"})
    assert res.exit_code == 0 and "violations" not in res.output.split("per expert kind")[1].splitlines()[2]
    assert "┃ CV" in res.output or " CV " in res.output
    assert "files match their sha256" in res.output


# ------------------------------------------------------------------------------ 10: full disk
def failing_fsync(match: str):
    """fsio._fsync that fails with ENOSPC for files whose path contains ``match``."""
    real = fsio._fsync

    def fsync(fd: int) -> None:
        if match in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    return fsync


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc to name the failing file")
def test_a_full_disk_is_one_line_and_keeps_every_earlier_file(cli, tmp_path, monkeypatch):
    root = tmp_path / "datasets"
    collect(cli, root, "a")
    collect(cli, root, "b", expert="safe", controller="cautious")
    v1 = sorted((p.relative_to(root), p.read_bytes()) for p in root.rglob("*") if p.is_file())
    run = tmp_path / "runs" / "r"
    json_output(cli("train", "--algo", "ppo-lag", "--env", "toy-cmdp", "--steps", "100", "--out", run,
                    "--checkpoint-every", "1", "--json", *TINY))
    checkpoints = {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()}
    json_output(cli("eval", "--run", run, "--episodes", "2", "--num-envs", "1", "--json"))
    report = tmp_path / "rep"
    assert cli("report", run, "--out", report, "--no-plots").exit_code == 0
    report_md, eval_json = (report / "report.md").read_bytes(), (run / "eval.json").read_bytes()
    store = tmp_path / "stores" / "s"
    assert cli("store", "build", "--reward", "a@v1", "--safe", "b@v1", "--root", root, "--out", store).exit_code == 0
    manifest = (store / "manifest.json").read_bytes()

    def one_line_enospc(res, progress=False):
        if progress:  # collect shows its finished episodes before the commit fails
            assert res.exit_code == 2 and "Traceback" not in res.output, res.output
            lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
            assert [ln for ln in lines if ln.startswith("error:")] == lines[-1:], res.output
            line = lines[-1]
        else:
            line = one_error_line(res)
        assert "No space left on device (ENOSPC); files saved earlier are unchanged" in line, line
        return line

    # a new dataset version (the commit's files), a checkpoint, eval.json, the report, a store
    monkeypatch.setattr(fsio, "_fsync", failing_fsync(".tmp-v2"))
    one_line_enospc(cli("collect", "--expert", "reward", "--env", "toy-cmdp", "--controller", "greedy",
                        "-n", 2, "--dataset", "a", "--root", root, "--seed", 5), progress=True)
    monkeypatch.setattr(fsio, "_fsync", failing_fsync("iter-"))
    line = one_line_enospc(cli("train", "--resume", run, "--steps", "200"))
    assert "iter-000003.pt" in line and "files saved earlier are unchanged" in line
    monkeypatch.setattr(fsio, "_fsync", failing_fsync("eval.json"))
    one_line_enospc(cli("eval", "--run", run, "--episodes", "3", "--num-envs", "1"))
    monkeypatch.setattr(fsio, "_fsync", failing_fsync("report.md"))
    one_line_enospc(cli("report", run, "--out", report, "--no-plots"))
    monkeypatch.setattr(fsio, "_fsync", failing_fsync(".s.build-"))
    one_line_enospc(cli("store", "build", "--reward", "a@v1", "--safe", "b@v1", "--root", root, "--out", store,
                        "--force"))
    monkeypatch.undo()

    # everything saved before is byte for byte what it was, and still reads
    from corkit.datasets import open_catalog
    from corkit.training import checkpoint as ckpt

    assert {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir() if not p.name.startswith(".")} \
        == checkpoints
    for p in (run / "checkpoints").iterdir():
        ckpt.load(p)
    assert (run / "eval.json").read_bytes() == eval_json and (report / "report.md").read_bytes() == report_md
    assert (store / "manifest.json").read_bytes() == manifest
    assert not [p for p in store.parent.iterdir() if p.name.startswith(".")]
    before = dict(v1)
    for rel, data in before.items():
        if rel.parts[1] == "v1":
            assert (root / rel).read_bytes() == data
    assert open_catalog(root).load("a@v1").validate()["ok"]
    # the finished episodes of the collect the disk stopped are kept, as after a crash: the next
    # command that opens the name commits them as v2 (and v1 is still the same v1)
    assert open_catalog(root).versions("a") == [1, 2]
    assert open_catalog(root).load("a@v2").num_episodes == 5
