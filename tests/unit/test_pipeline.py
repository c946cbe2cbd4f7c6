"""Pipeline engine: plan building, validation, caching, resume — on a small fake command set."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import typer

from corkit import pipeline as pl
from corkit.errors import CorkitError

CALLS: list[str] = []


def _fake_app() -> typer.Typer:
    app = typer.Typer()

    @app.command("make")
    def make(out: Path = typer.Option(...), value: int = typer.Option(1)):
        CALLS.append(f"make {out.name}")
        out.write_text(str(value))

    @app.command("add")
    def add(a: Path = typer.Option(...), b: Path = typer.Option(...), out: Path = typer.Option(...),
            fail: bool = typer.Option(False, "--fail/--no-fail")):
        CALLS.append(f"add {out.name}")
        if fail:
            raise typer.Exit(3)
        out.write_text(str(int(a.read_text()) + int(b.read_text())))

    @app.command("longjob")
    def longjob(out: Path = typer.Option(None), resume: Path = typer.Option(None),
                steps: int = typer.Option(4)):
        run = resume or out
        crash_at = int(os.environ.get("LONGJOB_CRASH_AT", -1))
        if out is not None and out.exists():
            raise typer.Exit(2)  # like `corkit train`: refuses to overwrite a run
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        done = int((run / "checkpoints/ck").read_text()) if resume else 0
        CALLS.append(f"longjob from {done}")
        for i in range(done, steps):
            if i == crash_at:
                raise RuntimeError("killed")
            (run / "checkpoints/ck").write_text(str(i + 1))

    grp = typer.Typer()

    @grp.command("show")
    def show(files: list[Path] = typer.Argument(...)):
        CALLS.append("report")

    app.add_typer(grp, name="report")
    return app


def _table() -> pl.CommandTable:
    out = pl.Artefact(lambda o, a: str(o["out"]))
    job = pl.Artefact(lambda o, a: str(o["out"]), creates=lambda o: o["out"],
                      resume=lambda o: ["longjob", "--resume", o["out"], "--steps", str(o["steps"])])
    return pl.CommandTable(_fake_app(), {"make": out, "add": out, "longjob": job})


PIPE = """
[pipeline]
name = "mini"
root = "{root}"
scale = ["value"]

[stages.x]
command = "make"
out = "${{root}}/x.txt"
value = 2

[stages.y]
command = "make"
out = "${{root}}/y.txt"
value = 3

[stages.sum]
command = "add"
a = "@x"
b = "@y"
out = "${{root}}/sum.txt"

[stages.show]
command = "report show"
args = ["@sum"]
"""


@pytest.fixture
def pipe_file(tmp_path):
    CALLS.clear()
    f = tmp_path / "mini.toml"
    f.write_text(PIPE.format(root=tmp_path / "out"))
    (tmp_path / "out").mkdir()
    return f


def _statuses(results):
    return {r.name: r.status for r in results}


def test_plan_orders_by_dependency(pipe_file):
    p = pl.load(pipe_file, commands=_table())
    assert p.order.index("sum") > p.order.index("x") and p.order.index("sum") > p.order.index("y")
    assert p.order[-1] == "show"
    assert p.stages["sum"].needs == ["x", "y"]
    assert p.downstream("y") == ["y", "sum", "show"]
    assert _statuses(pl.plan(p, commands=_table())) == dict.fromkeys(p.order, "pending")


def test_run_then_everything_cached(pipe_file, tmp_path):
    t = _table()
    p = pl.load(pipe_file, commands=t)
    res = pl.run(p, commands=t)
    assert _statuses(res) == dict.fromkeys(p.order, "done")
    assert (tmp_path / "out/sum.txt").read_text() == "5"
    CALLS.clear()
    res = pl.run(pl.load(pipe_file, commands=t), commands=t)
    assert _statuses(res) == dict.fromkeys(p.order, "cached") and CALLS == []
    assert _statuses(pl.plan(p, commands=t)) == dict.fromkeys(p.order, "cached")


def test_changed_option_reruns_exactly_the_dependents(pipe_file, tmp_path):
    t = _table()
    pl.run(pl.load(pipe_file, commands=t), commands=t)
    CALLS.clear()
    pipe_file.write_text(pipe_file.read_text().replace("value = 3", "value = 10"))
    p = pl.load(pipe_file, commands=t)
    assert _statuses(pl.plan(p, commands=t)) == {"x": "cached", "y": "pending", "sum": "pending", "show": "pending"}
    res = pl.run(p, commands=t)
    assert _statuses(res) == {"x": "cached", "y": "done", "sum": "done", "show": "done"}
    assert CALLS == ["make y.txt", "add sum.txt", "report"]
    assert (tmp_path / "out/sum.txt").read_text() == "12"


def test_deleted_output_is_rebuilt(pipe_file, tmp_path):
    t = _table()
    pl.run(pl.load(pipe_file, commands=t), commands=t)
    (tmp_path / "out/x.txt").unlink()
    CALLS.clear()
    res = pl.run(pl.load(pipe_file, commands=t), commands=t)
    assert _statuses(res)["x"] == "done" and "make x.txt" in CALLS


def test_failed_stage_then_resume(pipe_file, tmp_path):
    t = _table()
    text = pipe_file.read_text()
    pipe_file.write_text(text.replace('out = "${root}/sum.txt"', 'out = "${root}/sum.txt"\nfail = true'))
    with pytest.raises(CorkitError, match="stage 'sum' failed"):
        pl.run(pl.load(pipe_file, commands=t), commands=t)
    state = pl.State(tmp_path / "out")
    finished = {n for n, e in state.stages.items() if "key" in e}
    assert finished == {"x", "y"} and "started" in state.stages["sum"]  # the failed one only started
    pipe_file.write_text(pipe_file.read_text().replace("fail = true", "fail = false"))
    CALLS.clear()
    res = pl.run(pl.load(pipe_file, commands=t), commands=t)
    assert _statuses(res) == {"x": "cached", "y": "cached", "sum": "done", "show": "done"}
    assert CALLS == ["add sum.txt", "report"]


def test_only_from_force(pipe_file):
    t = _table()
    p = pl.load(pipe_file, commands=t)
    with pytest.raises(CorkitError, match="needs the output of 'x'"):
        pl.run(p, only="sum", commands=t)
    pl.run(p, commands=t)
    CALLS.clear()
    assert _statuses(pl.run(p, only="x", force=True, commands=t))["x"] == "done"
    assert CALLS == ["make x.txt"]
    CALLS.clear()
    res = pl.run(p, start="sum", commands=t)
    assert _statuses(res) == {"x": "cached", "y": "cached", "sum": "done", "show": "done"}
    CALLS.clear()
    assert set(_statuses(pl.run(p, force=True, commands=t)).values()) == {"done"} and len(CALLS) == 4
    with pytest.raises(CorkitError, match="unknown stage 'nope'"):
        pl.run(p, only="nope", commands=t)


def test_scale_and_overrides(pipe_file):
    t = _table()
    p = pl.load(pipe_file, scale=2, overrides=["sum.fail=false", "y.value=7"], commands=t)
    assert p.stages["x"].options["value"] == 4 and p.stages["y"].options["value"] == 7
    assert p.stages["sum"].options["fail"] is False
    with pytest.raises(CorkitError, match="STAGE.OPTION=VALUE"):
        pl.load(pipe_file, overrides=["novalue"], commands=t)
    with pytest.raises(CorkitError, match="unknown stage 'zz'"):
        pl.load(pipe_file, overrides=["zz.a=1"], commands=t)


def test_argv_maps_flags_and_args(pipe_file):
    t = _table()
    p = pl.load(pipe_file, commands=t)
    st = p.stages["sum"]
    assert t.argv(st, {"a": "A", "b": "B", "out": "O", "fail": False}, []) == \
        ["add", "--a", "A", "--b", "B", "--out", "O", "--no-fail"]
    assert t.argv(p.stages["show"], {}, ["f1", "f2"]) == ["report", "show", "f1", "f2"]


@pytest.mark.parametrize("body,message", [
    ('[stages.a]\ncommand = "make"\nout = "o"\nvalu = 1\n', "unknown option 'valu' for 'corkit make'"),
    ('[stages.a]\ncommand = "mak"\n', "unknown command 'mak'"),
    ('[stages.a]\ncommand = "report"\n', "'report' is a group"),
    ('[stages.a]\nout = "o"\n', "stage 'a' needs a 'command'"),
    ('[stages.a]\ncommand = "add"\na = "@b"\nb = "@b"\nout = "o"\n', "refers to unknown stage 'b'"),
    ('[stages.a]\ncommand = "add"\na = "@b"\nb = "@b"\nout = "o"\n[stages.b]\ncommand = "add"\na = "@a"\nb = "@a"\nout = "p"\n',
     "cycle: a -> b -> a"),
    ('[stages.a]\ncommand = "make"\nout = "${nowhere}/o"\n', r"unknown variable '\$\{nowhere\}'"),
    ('[stages.a\n', "invalid TOML"),
    ('[pipeline]\nname = "x"\n', "no \\[stages.NAME\\] tables"),
    ('[stagez.a]\ncommand = "make"\n[stages.b]\ncommand = "make"\nout = "o"\n', "unknown table"),
])
def test_validation_errors(tmp_path, body, message):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(CorkitError, match=message):
        pl.load(f, commands=_table())


def test_missing_file():
    with pytest.raises(CorkitError, match="not found"):
        pl.load("no/such/pipeline.toml", commands=_table())


def test_fingerprint_tracks_content(tmp_path):
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    (d / "sub/a.bin").write_bytes(b"abc")
    (d / ".hidden").write_text("ignored")
    f1 = pl.fingerprint(str(d))
    (d / ".hidden").write_text("changed")
    assert pl.fingerprint(str(d)) == f1
    (d / "sub/a.bin").write_bytes(b"abd")
    assert pl.fingerprint(str(d)) != f1
    assert pl.fingerprint(str(tmp_path / "missing")) is None


JOB = """
[pipeline]
root = "{root}"
[stages.job]
command = "longjob"
out = "${{root}}/run"
steps = {steps}
"""


def test_interrupted_stage_resumes_from_what_it_left(tmp_path, monkeypatch):
    CALLS.clear()
    f = tmp_path / "job.toml"
    f.write_text(JOB.format(root=tmp_path, steps=4))
    t = _table()
    monkeypatch.setenv("LONGJOB_CRASH_AT", "2")  # like a kill in the middle of `corkit train`
    with pytest.raises(RuntimeError, match="killed"):
        pl.run(pl.load(f, commands=t), commands=t)
    assert (tmp_path / "run/checkpoints/ck").read_text() == "2"
    monkeypatch.delenv("LONGJOB_CRASH_AT")
    res = pl.run(pl.load(f, commands=t), commands=t)  # same file: same key
    assert res[0].status == "done" and "resuming" in res[0].message
    assert CALLS == ["longjob from 0", "longjob from 2"]
    assert (tmp_path / "run/checkpoints/ck").read_text() == "4"
    assert pl.run(pl.load(f, commands=t), commands=t)[0].status == "cached"


def test_changed_stage_moves_the_old_output_aside(tmp_path):
    CALLS.clear()
    f = tmp_path / "job.toml"
    f.write_text(JOB.format(root=tmp_path, steps=4))
    t = _table()
    pl.run(pl.load(f, commands=t), commands=t)
    f.write_text(JOB.format(root=tmp_path, steps=3))
    res = pl.run(pl.load(f, commands=t), commands=t)
    assert res[0].status == "done" and "moved to" in res[0].message
    kept = list((tmp_path / ".pipeline/replaced").iterdir())
    assert len(kept) == 1 and (kept[0] / "checkpoints/ck").read_text() == "4"  # nothing lost
    assert (tmp_path / "run/checkpoints/ck").read_text() == "3"


MATRIX = """
[pipeline]
root = "{root}"

[stages.x]
command = "make"
out = "${{root}}/x${{seed}}.txt"
value = "${{seed}}"
matrix = {{ seed = [1, 2, 3] }}

[stages.y]
command = "make"
out = "${{root}}/y.txt"
value = 10

[stages.sum]
command = "add"
a = "@x"
b = "@y"
out = "${{root}}/sum${{seed}}.txt"
matrix = {{ seed = [1, 2, 3] }}

[stages.show]
command = "report show"
args = ["@sum"]
needs = ["x"]
"""


def test_matrix_stages_pair_by_shared_keys_and_fan_in(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(MATRIX.format(root=tmp_path))
    t = _table()
    p = pl.load(f, commands=t)
    assert [n for n in p.order if n.startswith("x")] == ["x[seed=1]", "x[seed=2]", "x[seed=3]"]
    assert p.stages["sum[seed=2]"].options["a"] == "@x[seed=2]"  # paired by the shared key
    assert p.stages["show"].args == ["@sum[seed=1]", "@sum[seed=2]", "@sum[seed=3]"]  # fan-in
    assert set(p.stages["show"].needs) == {"x[seed=1]", "x[seed=2]", "x[seed=3]",
                                           "sum[seed=1]", "sum[seed=2]", "sum[seed=3]"}
    pl.run(p, commands=t)
    assert [(tmp_path / f"sum{s}.txt").read_text() for s in (1, 2, 3)] == ["11", "12", "13"]
    # an override names the matrix stage as a whole, or one expansion
    p = pl.load(f, overrides=["x.value=7", "sum[seed=2].out=elsewhere.txt"], commands=t)
    assert [p.stages[f"x[seed={s}]"].options["value"] for s in (1, 2, 3)] == [7, 7, 7]
    assert p.stages["sum[seed=2]"].options["out"] == "elsewhere.txt"
    assert p.stages["sum[seed=1]"].options["out"].endswith("sum1.txt")
    with pytest.raises(CorkitError, match="matrix must map names to non-empty lists"):
        f.write_text(MATRIX.format(root=tmp_path).replace("seed = [1, 2, 3] }", "seed = [] }", 1))
        pl.load(f, commands=t)


def test_extends_starts_from_another_stage_and_overrides_its_own_keys(tmp_path):
    f = tmp_path / "e.toml"
    f.write_text(MATRIX.format(root=tmp_path) + """
[stages.sum-again]
extends = "sum"
out = "${{root}}/again${{seed}}.txt"

[stages.sum-twice]
extends = "sum-again"
matrix = {{ seed = [2] }}
b = "@x"
out = "${{root}}/twice${{seed}}.txt"
""".format())
    t = _table()
    p = pl.load(f, commands=t)
    again, twice = p.stages["sum-again[seed=3]"], p.stages["sum-twice[seed=2]"]
    # everything of `sum` (command, matrix, its references paired by seed) but the new output
    assert again.command == "add" and again.options["a"] == "@x[seed=3]" and again.options["b"] == "@y"
    assert again.options["out"] == f"{tmp_path}/again3.txt" and "extends" not in again.options
    assert {n for n in p.stages if n.startswith("sum-again")} == {f"sum-again[seed={s}]" for s in (1, 2, 3)}
    # a chain: sum's a (through sum-again), its own matrix, b and out
    assert [n for n in p.stages if n.startswith("sum-twice")] == ["sum-twice[seed=2]"]
    assert twice.options == {"a": "@x[seed=2]", "b": "@x[seed=2]", "out": f"{tmp_path}/twice2.txt"}
    pl.run(p, commands=t, targets=["sum-twice"])
    assert (tmp_path / "twice2.txt").read_text() == "4"  # x2 + x2


@pytest.mark.parametrize("tail,message", [
    ('[stages.z]\nextends = "nope"\n', "stage 'z' extends unknown stage 'nope'; known: x, y, sum, show"),
    ('[stages.z]\nextends = 3\n', "stage 'z': extends must be a stage name \\(a string\\), got 3"),
    ('[stages.z]\nextends = "y"\n', "stages 'y' and 'z' both write '.*y.txt'; give one of them its own out"),
    ('[stages.z]\nextends = "w"\n[stages.w]\nextends = "z"\n', "extend each other in a cycle: z -> w -> z$"),
    ('[stages.z]\nextends = "z"\n', "extend each other in a cycle: z -> z$"),
])
def test_bad_extends_is_one_line(tmp_path, tail, message):
    f = tmp_path / "e.toml"
    f.write_text(MATRIX.format(root=tmp_path) + tail)
    with pytest.raises(CorkitError, match=message):
        pl.load(f, commands=_table())


def test_target_runs_a_stage_and_what_it_needs_only(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(MATRIX.format(root=tmp_path))
    t = _table()
    p = pl.load(f, commands=t)
    CALLS.clear()
    res = _statuses(pl.run(p, commands=t, targets=["sum[seed=2]"]))
    assert {n for n, s in res.items() if s == "done"} == {"x[seed=2]", "y", "sum[seed=2]"}
    assert {n for n, s in res.items() if s == "skipped"} == set(p.order) - {"x[seed=2]", "y", "sum[seed=2]"}
    assert sorted(CALLS) == ["add sum2.txt", "make x2.txt", "make y.txt"]
    # a matrix stage's name selects all its cells; what ran before is cached
    res = _statuses(pl.run(p, commands=t, targets=["sum"]))
    assert res["sum[seed=2]"] == "cached" and res["sum[seed=1]"] == res["sum[seed=3]"] == "done"
    assert res["show"] == "skipped"
    assert _statuses(pl.plan(p, commands=t, targets=["show"]))["show"] == "pending"
    with pytest.raises(CorkitError, match="unknown --target 'nope'; known: show, sum, x, y"):
        pl.run(p, commands=t, targets=["nope"])
    with pytest.raises(CorkitError, match="--only runs one stage, --target"):
        pl.run(p, commands=t, only="y", targets=["sum"])


def test_var_overrides_a_vars_entry(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text(f'[pipeline]\nname = "v"\nroot = "{tmp_path}"\n[vars]\nval = "2"\n'
                 '[stages.x]\ncommand = "make"\nout = "${root}/x${val}.txt"\n')
    t = _table()
    assert pl.load(f, commands=t).stages["x"].options["out"].endswith("x2.txt")
    assert pl.load(f, commands=t, variables={"val": "9"}).stages["x"].options["out"].endswith("x9.txt")
    with pytest.raises(CorkitError, match="--var nope: .* has no such variable; known: val"):
        pl.load(f, commands=t, variables={"nope": "1"})
