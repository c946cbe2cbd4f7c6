"""benchmarks/line_search_stats.py: the line-search shares of a cell, by hand."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import line_search_stats  # noqa: E402

COLS = "iteration,line_search_beta,step_accepted,case\n"


def write_run(folder: Path, rows: list[str], cost_limit: float = 0.025) -> None:
    folder.mkdir(parents=True)
    (folder / "config.toml").write_text(f'[run]\nalgo = "trc"\ncost_limit = {cost_limit}\n[cor]\nenabled = false\n')
    (folder / "metrics.csv").write_text(COLS + "".join(rows))


def test_shares_over_every_update_of_every_seed(tmp_path, capsys):
    # seed a: full step (feasible-inactive), backtracked to 0.8 (infeasible), rejected (recovery)
    write_run(tmp_path / "a", ["1,1.0,1,3\n", "2,0.8,1,1\n", "3,0.64,0,0\n"])
    # seed b: backtracked to 0.5 (recovery); a row without a line search (nan) is not an update
    write_run(tmp_path / "b", ["1,0.5,1,0\n", "2,nan,nan,nan\n"])
    write_run(tmp_path / "old", ["1,0.9,,\n"])  # written before step_accepted was logged: not counted
    assert line_search_stats.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.startswith("| trc d=0.025 |"))
    # 4 updates: accepted 3/4; mean fraction (1 + 0.8 + 0 + 0.5)/4; full 1/4; backtracked 2/4;
    # cases: recovery 2/4, infeasible 1/4, feasible-active 0, feasible-inactive 1/4
    assert row == "| trc d=0.025 | 2 | 4 | 0.750 | 0.575 | 0.250 | 0.500 | 0.500 | 0.250 | 0.000 | 0.250 |"


def test_no_line_search_anywhere_is_one_line(tmp_path, capsys):
    write_run(tmp_path / "a", ["1,nan,nan,nan\n"])
    assert line_search_stats.main([str(tmp_path)]) == 2
    assert "no run with a logged line search" in capsys.readouterr().err
    assert line_search_stats.main([str(tmp_path / "nope")]) == 2
