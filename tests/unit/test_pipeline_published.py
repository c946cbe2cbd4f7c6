"""Published results: finished runs copy their small files out, a fresh clone resumes from them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import typer

from corkit import pipeline as pl
from corkit.errors import CorkitError
from corkit.pipeline.published import Published, portable_keys

CALLS: list[str] = []


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.command("train")
    def train(out: Path = typer.Option(...), steps: int = typer.Option(3)):
        CALLS.append(f"train {out.name}")
        (out / "checkpoints").mkdir(parents=True)
        (out / "checkpoints" / "ck").write_text(str(steps))
        (out / "config.toml").write_text(f"steps = {steps}\n")
        (out / "metrics.csv").write_text("iteration,ep_reward\n" + "".join(f"{i},{i * 1.5}\n" for i in range(steps)))

    @app.command("eval")
    def evaluate(run: Path = typer.Option(...)):
        CALLS.append(f"eval {run.name}")
        steps = int((run / "checkpoints" / "ck").read_text())  # needs the policy, like corkit eval
        (run / "eval.json").write_text(json.dumps({"reward": {"mean": steps * 2.0}}))

    @app.command("collect")
    def collect(policy: Path = typer.Option(...), out: Path = typer.Option(...)):
        CALLS.append("collect")
        out.write_text((policy / "checkpoints" / "ck").read_text())

    @app.command("report")
    def report(files: list[Path] = typer.Argument(...)):
        CALLS.append("report")

    return app


def _table() -> pl.CommandTable:
    run = pl.Artefact(lambda o, a: str(o["out"]), creates=lambda o: o["out"])
    return pl.CommandTable(_app(), {"train": run, "collect": pl.Artefact(lambda o, a: str(o["out"])),
                                    "eval": pl.Artefact(lambda o, a: str(Path(o["run"]) / "eval.json"))})


PIPE = """
[pipeline]
name = "sweep"
root = "{root}"
results = "{results}"

[vars]
steps = "3"

[stages.expert]
command = "train"
out = "${{root}}/expert"

[stages.demos]
command = "collect"
policy = "@expert"
out = "${{root}}/demos.txt"

[stages.cell]
command = "train"
matrix = {{ seed = [0, 1] }}
steps = "${{steps}}"
out = "${{root}}/runs/cell-s${{seed}}"
needs = ["demos"]

[stages.eval-cell]
command = "eval"
matrix = {{ seed = [0, 1] }}
run = "@cell"

[stages.report]
command = "report"
args = ["@cell"]
needs = ["eval-cell"]
"""


@pytest.fixture
def sweep(tmp_path):
    CALLS.clear()
    f = tmp_path / "sweep.toml"
    f.write_text(PIPE.format(root=tmp_path / "machine-a", results=tmp_path / "results"))
    return f


def run(f: Path, root: Path | None = None, **kw) -> dict[str, tuple[str, str]]:
    t = _table()
    variables = kw.pop("variables", None)
    text = f.read_text()
    if root is not None:
        f = f.with_name("moved.toml")
        f.write_text(text.replace(str(f.parent / "machine-a"), str(root)))
    res = pl.run(pl.load(f, commands=t, variables=variables), commands=t, **kw)
    return {r.name: (r.status, r.message) for r in res}


def test_finished_runs_publish_their_small_files(sweep, tmp_path):
    run(sweep)
    results = tmp_path / "results"
    assert sorted(str(p.relative_to(results)) for p in results.rglob("*") if p.is_file()) == [
        ".published.lock", "expert/config.toml", "expert/metrics.csv", "published.json",
        "runs/cell-s0/config.toml", "runs/cell-s0/eval.json", "runs/cell-s0/metrics.csv",
        "runs/cell-s1/config.toml", "runs/cell-s1/eval.json", "runs/cell-s1/metrics.csv"]  # no checkpoints
    record = json.loads((results / "published.json").read_text())["stages"]
    assert set(record) == {"expert", "cell[seed=0]", "cell[seed=1]", "eval-cell[seed=0]", "eval-cell[seed=1]"}
    local = tmp_path / "machine-a" / "runs" / "cell-s1" / "metrics.csv"
    assert (results / "runs/cell-s1/metrics.csv").read_bytes() == local.read_bytes()
    import hashlib
    assert record["cell[seed=1]"]["files"]["runs/cell-s1/metrics.csv"] == hashlib.sha256(local.read_bytes()).hexdigest()


def test_a_new_machine_resumes_from_the_results_and_reruns_only_what_needs_checkpoints(sweep, tmp_path):
    run(sweep)
    CALLS.clear()
    machine_b = tmp_path / "machine-b"
    status = run(sweep, root=machine_b)
    # the expert is retrained (its demonstrations need the policy); the cells and their
    # evaluations come from the results folder; the report runs on the restored folders
    assert CALLS == ["train expert", "collect", "report"]
    assert status["cell[seed=0]"] == ("cached", f"from {tmp_path / 'results'}")
    assert status["eval-cell[seed=1]"][0] == "cached" and status["report"][0] == "done"
    restored = machine_b / "runs" / "cell-s0"
    assert sorted(p.name for p in restored.iterdir()) == ["config.toml", "eval.json", "metrics.csv"]
    assert json.loads((restored / "eval.json").read_text()) == {"reward": {"mean": 6.0}}
    # once more on machine b: nothing moves, nothing runs
    CALLS.clear()
    status = run(sweep, root=machine_b)
    assert CALLS == [] and {s for s, _ in status.values()} == {"cached"}
    assert not (machine_b / ".pipeline" / "replaced").exists()


def test_the_plan_on_a_new_machine_shows_restorable_stages_and_the_stages_after_them(sweep, tmp_path):
    run(sweep)
    CALLS.clear()
    moved = sweep.with_name("moved.toml")
    moved.write_text(sweep.read_text().replace(str(tmp_path / "machine-a"), str(tmp_path / "machine-b")))
    t = _table()
    plan = {r.name: (r.status, r.message) for r in pl.plan(pl.load(moved, commands=t), commands=t)}
    assert CALLS == []
    results = f"from {tmp_path / 'results'}"
    # the evaluations read the restored run folders: cached as well, not "waits for upstream"
    assert plan["cell[seed=0]"] == plan["eval-cell[seed=1]"] == ("cached", results)
    assert plan["expert"] == ("pending", "never run") and plan["report"][0] == "pending"
    status = run(sweep, root=tmp_path / "machine-b")
    cached = lambda st: {n for n, (s, _) in st.items() if s == "cached"}  # noqa: E731
    assert cached(plan) == cached(status) == set(plan) - {"expert", "demos", "report"}  # the plan told the truth


def test_only_matching_configurations_and_intact_files_are_restored(sweep, tmp_path):
    run(sweep)
    shutil.rmtree(tmp_path / "machine-a")
    CALLS.clear()
    run(sweep, variables={"steps": "4"})  # another budget: another configuration, everything runs
    assert sorted(CALLS) == sorted(["train expert", "collect", "train cell-s0", "train cell-s1",
                                    "eval cell-s0", "eval cell-s1", "report"])
    shutil.rmtree(tmp_path / "machine-a")
    (tmp_path / "results/runs/cell-s1/metrics.csv").write_text("tampered\n")
    CALLS.clear()
    run(sweep, variables={"steps": "4"})
    # seed 1's record no longer matches its file, so seed 1 (and its evaluation) runs again
    assert sorted(CALLS) == sorted(["train expert", "collect", "train cell-s1", "eval cell-s1", "report"])


def test_a_local_attempt_in_the_way_is_moved_aside_not_mixed_in(sweep, tmp_path):
    run(sweep)
    machine_b = tmp_path / "machine-b"
    half = machine_b / "runs" / "cell-s0" / "checkpoints"
    half.mkdir(parents=True)
    (half / "ck").write_text("1")  # an interrupted local attempt of the same cell
    run(sweep, root=machine_b)
    assert not (machine_b / "runs" / "cell-s0" / "checkpoints").exists()
    assert len(list((machine_b / ".pipeline" / "replaced").iterdir())) == 1


def test_portable_keys_ignore_the_root_and_follow_upstream(sweep, tmp_path):
    t = _table()
    a = pl.load(sweep, commands=t)
    moved = sweep.with_name("b.toml")
    moved.write_text(sweep.read_text().replace("machine-a", "machine-b"))
    assert portable_keys(a) == portable_keys(pl.load(moved, commands=t))
    changed = portable_keys(pl.load(sweep, commands=t, overrides=["expert.out=elsewhere"]))
    assert changed["cell[seed=0]"] != portable_keys(a)["cell[seed=0]"]  # upstream changed


def test_two_publishers_into_one_folder_keep_each_others_entries(sweep, tmp_path):
    """Two publishers that each loaded the record before the other wrote (as two pipeline
    processes of one sweep do): the record ends with both entries, because each rewrite starts
    from the file, not from memory. (The lock around the rewrite is not exercised here.)"""
    run(sweep)
    record = tmp_path / "results" / "published.json"
    full = json.loads(record.read_text())["stages"]
    record.write_text(json.dumps({"stages": {}}))
    pipe = pl.load(sweep, commands=_table())
    first, second = Published(pipe), Published(pipe)  # both see an empty record
    root = tmp_path / "machine-a"
    assert first.publish("cell[seed=0]", str(root / "runs" / "cell-s0"))
    assert second.publish("cell[seed=1]", str(root / "runs" / "cell-s1"))
    merged = json.loads(record.read_text())["stages"]
    assert merged == {k: full[k] for k in ("cell[seed=0]", "cell[seed=1]")}


def test_an_unreadable_record_is_one_line(sweep, tmp_path):
    run(sweep)
    (tmp_path / "results" / "published.json").write_text("{not json")
    with pytest.raises(CorkitError, match="unreadable results record .*published.json"):
        Published(pl.load(sweep, commands=_table()))
    with pytest.raises(CorkitError, match="pipeline key 'results' must be a string"):
        sweep.write_text(sweep.read_text().replace(f'results = "{tmp_path / "results"}"', "results = 3"))
        pl.load(sweep, commands=_table())


# ------------------------------------------------------------- the Ray executor's order, on a fake Ray
def fake_table() -> pl.CommandTable:
    """The command table a worker rebuilds (module level: it travels by name)."""
    return pl.CommandTable(_app(), _table().artefacts, factory=fake_table)


class FakeRay:
    """Just enough of Ray for RayExecutor.drive: tasks run when waited for, oldest first (Ray's
    FIFO queue on a cluster with ``cpus`` CPUs); records what was in flight."""

    class exceptions:
        class RayTaskError(Exception):
            pass

        class WorkerCrashedError(Exception):
            pass

        class TaskCancelledError(Exception):
            pass

        class RayError(Exception):
            pass

    def __init__(self, cpus: int):
        self.cpus, self.submitted, self.results, self.max_in_flight, self.live = cpus, [], {}, 0, []

    def cluster_resources(self):
        return {"CPU": float(self.cpus)}

    def remote(self, fn):
        ray = self

        class Remote:
            def options(self, **kw):
                return self

            def remote(self, *args):
                ref = object()
                ray.live.append((ref, args))
                ray.submitted.append(args[1].name)
                ray.max_in_flight = max(ray.max_in_flight, len(ray.live))
                return ref

        return Remote()

    def wait(self, refs, num_returns=1, timeout=None):
        from corkit.pipeline.ray_executor import run_cell

        ref, args = self.live.pop(0)
        self.results[ref] = run_cell(*args)
        return [ref], []

    def get(self, ref):
        return self.results.pop(ref)

    def cancel(self, ref, force=False):
        pass


FOUR_CELLS = """
[pipeline]
name = "four"
root = "{root}"

[stages.cell]
command = "train"
matrix = {{ seed = [0, 1, 2, 3] }}
out = "${{root}}/runs/cell-s${{seed}}"

[stages.eval-cell]
command = "eval"
matrix = {{ seed = [0, 1, 2, 3] }}
run = "@cell"

[stages.report]
command = "report"
args = ["@cell"]
needs = ["eval-cell"]
"""


def test_the_ray_driver_keeps_the_cluster_full_and_evaluates_finished_cells_first(tmp_path, monkeypatch):
    """Four trainings on two CPUs: the driver keeps two cells in Ray at a time, and each
    finished cell's evaluation goes ahead of the trainings still to start (before, all four
    trainings were queued at once and every evaluation waited behind them)."""
    from corkit.pipeline.ray_executor import RayExecutor

    monkeypatch.chdir(tmp_path)
    CALLS.clear()
    f = tmp_path / "four.toml"
    f.write_text(FOUR_CELLS.format(root=tmp_path / "out"))
    pipe = pl.load(f, commands=fake_table())
    executor = RayExecutor(cpus_per_cell=1.0, poll_s=0.0)
    executor.ray = fake = FakeRay(cpus=2)
    executor.drive(pl.runner._Execution(pipe, fake_table(), None, None, False, False, None))
    assert fake.max_in_flight == 2
    assert fake.submitted == ["cell[seed=0]", "cell[seed=1]", "eval-cell[seed=0]", "eval-cell[seed=1]",
                              "cell[seed=2]", "cell[seed=3]", "eval-cell[seed=2]", "eval-cell[seed=3]", "report"]
