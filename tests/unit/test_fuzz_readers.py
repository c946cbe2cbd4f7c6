"""Fuzzed readers: flip and truncate bytes in every kind of file corkit reads.

Each property takes one small, real artefact (a dataset version, a fitted store, a training
checkpoint, a pipeline state, an HDF5 export, a run directory), damages one of its files —
1 to 4 flipped bytes, or a cut at a random length — and reads it the way corkit does. The only
acceptable outcomes are a :class:`CorkitError` (one clear line) or, where a hash covers the
file, exactly the numbers the undamaged artefact gives. Never a traceback, never different
numbers from a hashed file. Examples are bounded (the whole file runs in well under a minute).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from corkit.errors import CorkitError
from store_helpers import build, make_dataset

# CI runs a fixed, bounded set of examples; CORKIT_FUZZ_SCALE=20 explores 20 times as many, new ones
# each run (a deeper search by hand)
SCALE = float(os.environ.get("CORKIT_FUZZ_SCALE", "1"))
SETTINGS = settings(max_examples=25, deadline=None, derandomize=SCALE == 1, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def examples(n: int) -> settings:
    return settings(SETTINGS, max_examples=max(1, int(n * SCALE)))


@st.composite
def damage(draw, size: int):
    """("flip", [(offset, xor mask) …]) or ("cut", new length) for a file of ``size`` bytes."""
    if size == 0 or draw(st.booleans()):
        return "cut", draw(st.integers(0, max(size - 1, 0)))
    flips = draw(st.lists(st.tuples(st.integers(0, size - 1), st.integers(1, 255)), min_size=1, max_size=4,
                          unique_by=lambda f: f[0]))
    return "flip", flips


def apply(path: Path, how) -> None:
    raw = bytearray(path.read_bytes())
    path.chmod(0o644)  # dataset versions are read-only
    kind, arg = how
    if kind == "cut":
        raw = raw[:arg]
    else:
        for offset, mask in arg:
            raw[offset] ^= mask
    path.write_bytes(bytes(raw))


def outcome(read):
    """What ``read()`` gives: ("ok", value) or ("error", message); anything else propagates."""
    try:
        return "ok", read()
    except CorkitError as exc:
        message = str(exc)
        assert message and "\n" not in message.strip(), message  # one line
        assert "Traceback" not in message
        return "error", message


def same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and \
            np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return a == b


class Fixture:
    """An artefact folder; ``case()`` gives a fresh copy of it to damage."""

    def __init__(self, root: Path):
        self.root = root
        self._tmp: list[tempfile.TemporaryDirectory] = []

    def case(self) -> Path:
        tmp = tempfile.TemporaryDirectory(prefix="corkit-fuzz-")
        self._tmp.append(tmp)
        dest = Path(tmp.name) / self.root.name
        shutil.copytree(self.root, dest, symlinks=True)
        return dest

    def done(self) -> None:
        while self._tmp:
            tmp = self._tmp.pop()
            for p in Path(tmp.name).rglob("*"):  # read-only dataset files and folders
                p.chmod(0o755 if p.is_dir() else 0o644)
            tmp.cleanup()


def files(root: Path, *patterns: str) -> list[str]:
    return sorted({p.relative_to(root).as_posix() for pat in patterns for p in root.glob(pat) if p.is_file()})


# ---------------------------------------------------------------------------------- datasets
@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    make_dataset(root, "demo", shift=0.5, n=4, length=12, dim=2, act_dim=1, env_id="toy-cmdp")
    return root


def read_dataset(root: Path):
    from corkit.datasets import load
    from corkit.datasets.summary import describe

    ds = load("demo@v1", root=root)
    eps = ds.episodes
    info = describe(ds)  # verifies every file first
    return {"states": ds.states(), "actions": ds.actions(), "rewards": ds.column("next.reward"),
            "episodes": {c: eps[c].to_numpy() for c in ("episode_index", "length", "return", "cost",
                                                          "violations", "success", "expert")},
            "stats": {k: v for k, v in ds.stats["observation.state"].items()},
            "tasks": ds.tasks, "totals": (ds.num_episodes, ds.num_frames, ds.obs_dim, ds.env_id),
            "experts": info["experts"], "content_hash": ds.content_hash}


DATASET_FILES = ["data/chunk-000/file-000.parquet", "meta/info.json", "meta/stats.json",
                 "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/corkit.json"]


@pytest.mark.parametrize("rel", DATASET_FILES)
def test_damaged_dataset_files_are_refused_or_read_exactly(dataset, rel):
    fx = Fixture(dataset)
    truth = read_dataset(dataset)
    size = (dataset / "demo" / "v1" / rel).stat().st_size

    @examples(25)
    @given(st.data())
    def check(data):
        case = fx.case()
        apply(case / "demo" / "v1" / rel, data.draw(damage(size)))
        kind, value = outcome(lambda: read_dataset(case))
        if kind == "ok":  # only possible where the damage missed everything the numbers rest on
            assert same(value, truth), f"{rel}: a damaged file gave different numbers"
        from corkit.datasets.catalog import Catalog
        from corkit.datasets.summary import catalog_rows

        rows = catalog_rows(Catalog(case, recover=False))
        assert [r["ref"] for r in rows] == ["demo@v1"]  # the damaged version is listed, marked
        assert rows[0]["ok"] == (kind == "ok")
        if kind == "error":
            from corkit.datasets.validate import validate_version

            with pytest.raises(CorkitError):
                validate_version(case / "demo" / "v1", ref="demo@v1")

    try:
        check()
    finally:
        fx.done()


def test_store_build_refuses_a_damaged_source(dataset, tmp_path):
    """The store build streams the frames: a flipped byte is found in that pass, nothing is written."""
    from corkit.store import build_store, BuildConfig

    make_dataset(dataset, "safe", shift=-0.5, n=3, length=12, dim=2, act_dim=1, env_id="toy-cmdp",
                 expert="safe_expert", seed=1)
    fx = Fixture(dataset)
    rel = "data/chunk-000/file-000.parquet"
    size = (dataset / "demo" / "v1" / rel).stat().st_size
    good = build_store(BuildConfig(out=tmp_path / "good", reward=["demo@v1"], safe=["safe@v1"], root=dataset))

    @examples(25)
    @given(flips=st.lists(st.tuples(st.integers(0, size - 1), st.integers(1, 255)), min_size=1, max_size=4,
                          unique_by=lambda f: f[0]))  # distinct offsets: two equal flips would cancel
    def check(flips):
        case = fx.case()
        apply(case / "demo" / "v1" / rel, ("flip", flips))
        out = case.parent / "store"
        kind, _ = outcome(lambda: build_store(BuildConfig(out=out, reward=["demo@v1"], safe=["safe@v1"],
                                                          root=case)))
        assert kind == "error" and not out.exists(), "a corrupt source went into a store"
        assert not list(case.parent.glob(".store.build-*"))

    try:
        check()
    finally:
        fx.done()
    assert (good / "manifest.json").is_file()


# ------------------------------------------------------------------------------------ stores
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from corkit.store import FitConfig, fit_store

    root = tmp_path_factory.mktemp("st")
    path, _, _ = build(root, dim=3, n_reward=4, n_safe=3)
    fit_store(FitConfig(store=path))
    return path


def read_store(path: Path, verify: bool):
    import corkit.store

    s = corkit.store.open(path, verify=verify)
    probe = np.linspace(-1, 1, 12, dtype=np.float32).reshape(4, 3)
    return {"reward": np.array(s.states("reward")), "safe": np.array(s.states("safe")),
            "reward_actions": np.array(s.actions("reward")), "cor": np.asarray(s.cor(probe)),
            "episodes": {c: s.episodes[c].to_numpy() for c in ("set", "start", "stop", "length", "return")},
            "hash": s.content_hash, "alpha": s.alpha}


@pytest.mark.parametrize("rel", ["reward_states.npy", "safe_actions.npy", "episodes.parquet",
                                 "manifest.json", "stats.json"])
@pytest.mark.parametrize("verify", [False, True])
def test_damaged_store_files_are_refused_or_read_exactly(store, rel, verify):
    fx = Fixture(store)
    truth = read_store(store, verify)
    size = (store / rel).stat().st_size

    @examples(25)
    @given(st.data())
    def check(data):
        case = fx.case()
        apply(case / rel, data.draw(damage(size)))
        kind, value = outcome(lambda: read_store(case, verify))
        if kind == "ok":
            assert same(value, truth), f"{rel}: a damaged store gave different numbers"

    try:
        check()
    finally:
        fx.done()


# ------------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from corkit.training import TrainConfig, train

    from corkit.evaluate import EvalConfig, run_eval

    out = tmp_path_factory.mktemp("run") / "ppo"
    cfg = TrainConfig(algo="ppo-lag", env_id="toy-cmdp", steps=100, out=str(out), num_envs=1,
                      checkpoint_every=1, tensorboard=False, torch_threads=1,
                      algo_overrides={"n_steps": 50, "hidden_sizes": [8], "value_epochs": 1})
    run = train(cfg)
    run_eval(EvalConfig(run=run, episodes=2, num_envs=1))  # eval.json, read by the report
    return run


def read_checkpoint(path: Path):
    from corkit.training import load_policy
    from corkit.training import checkpoint as ckpt

    data = ckpt.load(path)
    policy = load_policy(path)
    obs = np.linspace(-1, 1, 6, dtype=np.float32).reshape(3, 2)
    return {"act": policy.act(obs, deterministic=True), "iteration": data["trainer"]["iteration"],
            "env": policy.env_id, "toml": data["config_toml"]}


def test_damaged_checkpoints_are_refused_or_read_exactly(run_dir):
    from corkit.training import checkpoint as ckpt

    fx = Fixture(run_dir)
    rel = ckpt.list_checkpoints(run_dir)[-1][1].relative_to(run_dir).as_posix()
    truth = read_checkpoint(run_dir / rel)
    size = (run_dir / rel).stat().st_size

    @examples(40)
    @given(st.data())
    def check(data):
        case = fx.case()
        apply(case / rel, data.draw(damage(size)))
        kind, value = outcome(lambda: read_checkpoint(case / rel))
        if kind == "ok":
            assert same(value, truth), "a damaged checkpoint gave a different policy"

    try:
        check()
    finally:
        fx.done()


def test_damaged_run_files_give_a_report_or_one_line(run_dir, tmp_path):
    """config.toml, metrics.csv and eval.json have no hash: a report or a clean error, never a
    traceback."""
    from corkit.reporting.report import ReportConfig, build_report
    from corkit.training.config import TrainConfig

    fx = Fixture(run_dir)
    for rel in ("config.toml", "metrics.csv", "eval.json"):
        size = (run_dir / rel).stat().st_size

        @examples(15)
        @given(st.data())
        def check(data):
            case = fx.case()
            apply(case / rel, data.draw(damage(size)))
            outcome(lambda: build_report(ReportConfig(runs=[case], out=case.parent / "rep", plots=False)))
            outcome(lambda: TrainConfig.from_toml(case / "config.toml"))

        try:
            check()
        finally:
            fx.done()


# --------------------------------------------------------------------------- pipeline state
def test_damaged_pipeline_state_is_one_line_or_a_well_formed_state(tmp_path):
    from corkit.pipeline.state import STATE_FILE, State

    root = tmp_path / "pipe"
    s = State(root)
    s.record("collect", {"key": "a" * 16, "output": "demo@v1", "fingerprint": "f" * 64, "seconds": 1.5})
    s.record("train", {"started": "b" * 16})
    fx = Fixture(root)
    size = (root / STATE_FILE).stat().st_size

    @examples(60)
    @given(st.data())
    def check(data):
        case = fx.case()
        apply(case / STATE_FILE, data.draw(damage(size)))
        kind, value = outcome(lambda: State(case).stages)
        if kind == "ok":  # a cache: any well-formed content only makes stages rerun
            assert isinstance(value, dict) and all(isinstance(e, dict) for e in value.values())
            for e in value.values():
                assert all(e.get(k) is None or isinstance(e[k], str)
                           for k in ("key", "started", "output", "fingerprint"))

    try:
        check()
    finally:
        fx.done()


# ------------------------------------------------------------------------------------- HDF5
def test_damaged_hdf5_exports_are_refused_or_imported_exactly(dataset, tmp_path):
    pytest.importorskip("h5py")
    from corkit.datasets import load
    from corkit.datasets.hdf5 import export_hdf5, import_hdf5

    folder = tmp_path / "h5"
    folder.mkdir()
    src = load("demo@v1", root=dataset)
    export_hdf5(src, folder / "demo.h5")
    truth = {"states": src.states(), "actions": src.actions(), "rewards": src.column("next.reward"),
             "returns": src.episodes["return"].to_numpy()}
    fx = Fixture(folder)
    size = (folder / "demo.h5").stat().st_size

    @examples(40)
    @given(st.data())
    def check(data):
        case = fx.case()
        apply(case / "demo.h5", data.draw(damage(size)))

        def imported():
            ds = import_hdf5(case / "demo.h5", "imp", root=case / "datasets")
            return {"states": ds.states(), "actions": ds.actions(), "rewards": ds.column("next.reward"),
                    "returns": ds.episodes["return"].to_numpy()}

        kind, value = outcome(imported)
        if kind == "ok":
            assert same(value, truth), "a damaged export was imported with different numbers"
        else:  # nothing written
            assert not (case / "datasets" / "imp").exists()

    try:
        check()
    finally:
        fx.done()
