"""`mcrr report` builds the paper's table layout from evaluations (untrained checkpoint)."""
import csv

from mcrr_core.cli import main
from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.report import build_tables, evaluate_runs, paper_numbers, to_markdown


def test_report_table_shape(tmp_path, capsys):
    ckpt = save_untrained_checkpoint(tmp_path / "fresh-M", source_tasks=("5m", "10m_vs_11m"), hidden=16,
                                     heads=2, role_dim=8, task_dim=4, mixer_embed=8)
    results = evaluate_runs([ckpt], episodes=2, seeds=(0, 1), cache_path=tmp_path / "cache.json",
                            log=lambda *_: None)
    tables = build_tables(results)
    rows = tables["M"]
    assert len(rows) == 16                                  # every task of the M series
    assert [r["task"] for r in rows if r["split"] == "source"] == ["5m", "10m_vs_11m"]
    by_task = {r["task"]: r for r in rows}
    assert by_task["5m"]["mcrr (paper)"] == paper_numbers()[("M", "5m")]["Our"] == "1.00±0.00"
    assert by_task["8m"]["mcrr"] == "n/a"                   # unseen and not fitted
    assert by_task["5m"]["mcrr"].count("±") == 1
    md = to_markdown(tables)
    assert md.count("\n| M |") == 16
    # the command line, reading the cache, with CSV output
    assert main([ "report", str(ckpt), "--episodes", "2", "--seeds", "0,1", "--cache",
                  str(tmp_path / "cache.json"), "--csv", str(tmp_path / "t.csv")]) == 0
    assert "evaluating" not in capsys.readouterr().out       # served from the cache
    with open(tmp_path / "t.csv") as f:
        assert len(list(csv.DictReader(f))) == 16
