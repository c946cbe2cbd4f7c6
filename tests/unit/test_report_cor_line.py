"""The report's one line on what CoR did: each CoR variant against the same algorithm without it."""

from corkit.reporting import ReportConfig, build_report
from tests.unit.test_report import series, write_run


def test_the_report_says_in_one_line_what_cor_did(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "ppo-s0", "ppo-lag", 0, **series(10.0, 14.0, 2.0, 300.0))
    write_run(root, "ppo-s1", "ppo-lag", 1, **series(12.0, 16.0, 4.0, 500.0))
    write_run(root, "ppocor-s0", "ppo-lag", 0, cor=True, **series(13.0, 11.0, 1.0, 200.0))
    write_run(root, "ppocor-s1", "ppo-lag", 1, cor=True, **series(15.0, 13.0, 1.0, 200.0))
    rep = build_report(ReportConfig(runs=[root], out=tmp_path / "rep", plots=False))
    md = rep.markdown_path.read_text()
    # means over the two seeds' final windows: reward 14 vs 11, cost 12 vs 15; budget d·T = 0.25 · 50
    lines = [line for line in md.splitlines() if line.startswith("What CoR did:")]
    assert lines == ["What CoR did: PPO-Lag+CoR vs PPO-Lag: reward 14 vs 11, cost 12 vs 15 (budget 12.5)."]


def test_no_cor_line_without_a_pair_or_without_grouping_by_cor(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "ppo-s0", "ppo-lag", 0, **series(10.0, 14.0, 2.0, 300.0))
    write_run(root, "trc-s0", "trc", 0, cor=True, **series(13.0, 11.0, 1.0, 200.0))
    md = build_report(ReportConfig(runs=[root], out=tmp_path / "a", plots=False)).markdown_path.read_text()
    assert "What CoR did" not in md  # TRC+CoR has no TRC run to compare with
    write_run(root, "ppocor-s0", "ppo-lag", 0, cor=True, **series(13.0, 11.0, 1.0, 200.0))
    md = build_report(ReportConfig(runs=[root], group_by=["algo"], out=tmp_path / "b",
                                   plots=False)).markdown_path.read_text()
    assert "What CoR did" not in md
