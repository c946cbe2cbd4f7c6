"""benchmarks/cor_diagnostics.py: per-fifth shaping and task quantities, by hand."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import cor_diagnostics  # noqa: E402

COLS = "iteration,ep_reward,ep_reward_shaped,ep_cost,ep_cost_shaped,ep_length,cor_mean,multiplier\n"


def write_run(folder: Path, rows: list[str], cor: bool) -> None:
    folder.mkdir(parents=True)
    cor_table = ('[cor]\nenabled = true\nkernel = "classifier"\nshaping = "potential"\nlambda_r = 0.1\n'
                 if cor else "[cor]\nenabled = false\n")
    (folder / "config.toml").write_text(f'[run]\nalgo = "trc"\ncost_limit = 0.025\n{cor_table}')
    (folder / "metrics.csv").write_text(COLS + "".join(rows))


def test_per_step_quantities_by_hand(tmp_path, capsys):
    # 5 rows = one per fifth; episode 100 steps: reward 2 → 0.02 a step, shaping (2.5 − 2)/100
    rows = [f"{i},2.0,2.5,10.0,10.2,100,0.6,{0.1 * i}\n" for i in range(1, 6)]
    write_run(tmp_path / "a", rows, cor=True)
    write_run(tmp_path / "b", [r.replace("0.6,", "0.8,") for r in rows], cor=True)
    write_run(tmp_path / "c", rows, cor=False)
    assert cor_diagnostics.main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    cell = next(ln for ln in out.splitlines() if ln.startswith("| trc+CoR classifier potential λr=0.1 d=0.025 | 2 |"))
    assert cell.endswith("| 0.02 | 0.02 | 0.02 | 0.02 | 0.02 |")  # task reward a step
    lines = out.splitlines()
    i = lines.index(cell)
    assert lines[i + 1].endswith("| 0.005 | 0.005 | 0.005 | 0.005 | 0.005 |")  # reward shaping a step
    assert lines[i + 4] .endswith("| 0.7 | 0.7 | 0.7 | 0.7 | 0.7 |")           # CoR: mean of 0.6 and 0.8
    assert lines[i + 5].endswith("| 0.1 | 0.2 | 0.3 | 0.4 | 0.5 |")            # the multiplier's path
    assert "| trc d=0.025 | 1 |" in out
    assert cor_diagnostics.main([str(tmp_path / "nothing")]) == 2
