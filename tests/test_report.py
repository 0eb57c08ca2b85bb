"""`mcrr report` builds the paper's table layout from evaluations (untrained checkpoint)."""

import csv

import pytest

from mcrr_core.cli import main
from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.report import build_tables, evaluate_runs, paper_numbers, to_markdown


def test_report_table_shape(tmp_path, capsys):
    ckpt = save_untrained_checkpoint(
        tmp_path / "fresh-M",
        source_tasks=("5m", "10m_vs_11m"),
        hidden=16,
        heads=2,
        role_dim=8,
        task_dim=4,
        mixer_embed=8,
    )
    results = evaluate_runs([ckpt], episodes=2, seeds=(0, 1), cache_path=tmp_path / "cache.json", log=lambda *_: None)
    tables = build_tables(results)
    rows = tables["M"]
    assert len(rows) == 16  # every task of the M series
    assert [r["task"] for r in rows if r["split"] == "source"] == ["5m", "10m_vs_11m"]
    by_task = {r["task"]: r for r in rows}
    assert by_task["5m"]["mcrr (paper)"] == paper_numbers()[("M", "5m")]["Our"] == "1.00±0.00"
    assert by_task["8m"]["mcrr"] == "n/a"  # unseen and not fitted
    assert by_task["5m"]["mcrr"].count("±") == 1
    md = to_markdown(tables)
    assert md.count("\n| M |") == 16
    # the command line, reading the cache, with CSV output
    assert (
        main(
            [
                "report",
                str(ckpt),
                "--episodes",
                "2",
                "--seeds",
                "0,1",
                "--cache",
                str(tmp_path / "cache.json"),
                "--csv",
                str(tmp_path / "t.csv"),
            ]
        )
        == 0
    )
    assert "evaluating" not in capsys.readouterr().out  # served from the cache
    with open(tmp_path / "t.csv") as f:
        assert len(list(csv.DictReader(f))) == 16


def test_report_adds_the_finetuning_section(tmp_path):
    import json

    import pytest

    from mcrr_core.report import finetune_markdown

    f = tmp_path / "curves.json"
    f.write_text(
        json.dumps(
            {
                "task": "4m_vs_5m",
                "checkpoint": "checkpoints/x",
                "curves": {
                    "role-aided initialisation": [[10_050, 0.25], [20_100, 0.75]],
                    "from scratch": [[10_010, 0.0], [20_030, 0.5], [30_000, 0.5]],
                },
            }
        )
    )
    md = finetune_markdown(f)
    assert "Fine-tuning on 4m_vs_5m" in md
    assert "| 1 | 20,100 | 0.75 | 20,030 | 0.50 |" in md
    assert "| 2 |  |  | 30,000 | 0.50 |" in md
    # final, mean over the curve, first evaluation at or above 0.5
    assert "| role-aided initialisation | 0.75 | 0.50 | 20,100 steps |" in md
    assert "| from scratch | 0.50 | 0.33 | 20,030 steps |" in md
    f.write_text("{}")
    with pytest.raises(ValueError, match="curves.json: not a curves.json"):
        finetune_markdown(f)


def test_learning_curves_pick_one_evaluation_per_interval(tmp_path):
    import json

    import pytest

    from mcrr_core.report import learning_curves_markdown

    ev = lambda w: {"5m": {"win_rate": w, "return": 10 * w}, "10m_vs_11m": {"win_rate": w / 2, "return": 5 * w}}
    rows = [
        {"env_steps": s, "eval": ev(w)}
        for s, w in [(100, 0.0), (60_000, 0.25), (110_000, 0.5), (150_000, 0.75), (230_000, 1.0)]
    ]
    rows.insert(2, {"env_steps": 80_000, "losses": {}})  # a record without evaluation
    rows[3]["losses"] = {"q_tot": 7.25}
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "config.json").write_text(json.dumps({"source_tasks": ["5m", "10m_vs_11m"]}))
    md = learning_curves_markdown(tmp_path, every=100_000)
    lines = md.splitlines()
    assert lines[0] == "| env steps | 5m | 10m_vs_11m | Q_tot |"
    assert [line.split(" | ")[0] for line in lines[2:]] == ["| 100", "| 110,000", "| 230,000"]
    assert "| 110,000 | 0.50 (5.0) | 0.25 (2.5) | 7.2 |" in md
    assert "| 230,000 | 1.00 (10.0) | 0.50 (5.0) | - |" in md
    (tmp_path / "metrics.jsonl").unlink()
    with pytest.raises(ValueError, match="no metrics.jsonl"):
        learning_curves_markdown(tmp_path)


def test_comparison_averages_training_runs_and_checks_the_papers_ordering():
    from mcrr_core.report import comparison_markdown

    def run(name, variant, seed, source, unseen, steps=1_000_000):
        rows = [
            {
                "checkpoint": name,
                "name": name,
                "variant": variant,
                "series": "M",
                "training_seed": seed,
                "env_steps": steps,
                "task": t,
                "kind": "source",
                "win_rate": source,
            }
            for t in ("5m", "8m_vs_9m")
        ]
        return rows + [
            {
                "checkpoint": name,
                "name": name,
                "variant": variant,
                "series": "M",
                "training_seed": seed,
                "env_steps": steps,
                "task": t,
                "kind": "unseen",
                "win_rate": w,
            }
            for t, w in zip(("3m", "7m_vs_8m"), unseen)
        ]

    results = (
        run("a0", "mcrr", 0, 1.0, (1.0, 0.4))
        + run("a1", "mcrr", 1, 1.0, (1.0, 0.2))
        + run("b0", "mattar", 0, 0.5, (1.0, 0.5), steps=1_500_000)
    )
    md = comparison_markdown(results)
    assert "| a1 | mcrr | 1 | 1,000,000 | 1.00 | 0.60 |" in md
    assert "| mcrr | 2 | 0.65±0.05 |" in md  # mean and spread over the two runs
    assert "**does not hold** here (mcrr 0.650 < mattar 0.750" in md
    assert "the check needs 3 seeds each" in md and "unequal budgets" in md
    # an unseen task without a fitted representation keeps the run out of the method mean
    results[-1]["win_rate"] = None
    md = comparison_markdown(results)
    assert "(1 of 2 tasks)" in md and "\n| mattar | 1 |" not in md and "ordering" not in md


def test_a_run_that_collapsed_late_is_flagged_and_the_ordering_also_checked_without_it():
    from mcrr_core.report import comparison_markdown, training_eval_summary

    ev = lambda a, b: {"5m": {"win_rate": a, "return": 0}, "8m_vs_9m": {"win_rate": b, "return": 0}}
    rows = [{"env_steps": s, "eval": ev(a, b)} for s, a, b in [(100, 0, 0), (50_000, 1.0, 0.5), (90_000, 0.5, 0.0)]]
    rows.insert(1, {"env_steps": 20_000, "losses": {}})  # a record without evaluation
    summary = training_eval_summary(rows)  # mean source win rate per evaluation: 0, 0.75, 0.25
    assert summary == {"train_eval_best": 0.75, "train_eval_best_step": 50_000, "train_eval_last": 0.25}
    assert training_eval_summary(None) == {}  # a checkpoint saved without its metric log
    # the first evaluation whose first-step Q_tot passed 1.1 x the largest return (20) is named
    over = {"q_tot_start": 25.0, "return_bound": 20.0}
    rows[-1]["eval"]["5m"].update(over)
    assert training_eval_summary(rows)["train_values_diverged_step"] == 90_000

    def run(name, variant, unseen, best, last):
        return [
            {
                "checkpoint": name,
                "name": name,
                "variant": variant,
                "series": "M",
                "training_seed": 0,
                "env_steps": 1_000_000,
                "task": t,
                "kind": k,
                "win_rate": w,
                "train_eval_best": best,
                "train_eval_best_step": 500_000,
                "train_eval_last": last,
            }
            for t, k, w in (("5m", "source", 1.0), ("3m", "unseen", unseen))
        ]

    results = (
        run("a0", "mcrr", 0.6, 0.9, 0.8) + run("b0", "no_role", 0.7, 0.9, 0.5) + run("b1", "no_role", 0.0, 0.9, 0.4)
    )  # 0.4 < half of 0.9: collapsed
    for r in results[-2:]:
        r["train_values_diverged_step"] = 700_000
    md = comparison_markdown(results)
    assert (
        "| b1 | no_role | 0 | 1,000,000 | 1.00 | 0.00 | 0.90 at 500,000, 0.40 (collapsed) "
        "(values above the return bound from 700,000) |"
    ) in md
    assert "| b0 | no_role | 0 | 1,000,000 | 1.00 | 0.70 | 0.90 at 500,000, 0.50 |" in md
    assert "**holds** here (mcrr 0.600 >= no_role 0.350" in md
    assert (
        "Without b1: paper's ordering on unseen tasks (mcrr >= no_role): **does not hold** here (mcrr 0.600 < no_role 0.700"
        in md
    )


def test_welch_test_against_a_hand_computation():
    import pytest

    from mcrr_core.report import welch_test

    # means 0.7 and 0.6; sample variances 0.01 each; se^2 = 0.01/3 + 0.01/3; t = 0.1 / sqrt(0.02/3)
    # = 1.2247; Welch-Satterthwaite dof = (0.02/3)^2 / (2 * (0.01/3)^2 / 2) = 4; two-sided p of
    # t = 1.2247 on 4 dof = 0.2879 (table of Student's t)
    diff, t, p = welch_test([0.6, 0.7, 0.8], [0.5, 0.6, 0.7])
    assert diff == pytest.approx(0.1) and t == pytest.approx(1.22474, abs=1e-4)
    assert p == pytest.approx(0.2879, abs=1e-3)
    assert welch_test([0.6], [0.5, 0.7]) is None  # one run: no spread to test against
    assert welch_test([0.5, 0.5], [0.5, 0.5]) is None


def test_ordering_check_tests_each_link_over_training_runs():
    from mcrr_core.report import ordering_verdict

    verdict = ordering_verdict(
        {"mcrr": [0.6, 0.7, 0.8], "no_role": [0.5, 0.6, 0.7], "mattar": [0.1, 0.11, 0.12]}, {1_000_000}
    )
    assert "**holds** here (mcrr 0.700 >= no_role 0.600 >= mattar 0.110)" in verdict
    assert "mcrr - no_role = +0.100 (Welch t = 1.22, p = 0.29, 3 vs 3 runs; not significant at 0.05)" in verdict
    assert "no_role - mattar = +0.490" in verdict and "mcrr - mattar = +0.590" in verdict
    assert verdict.count("not significant") == 1


def test_curves_of_several_runs_side_by_side(tmp_path):
    import json

    from mcrr_core.report import compare_curves_markdown

    for name, points in {"a": [(100, 0.0), (120_000, 0.5), (250_000, 1.0)], "b": [(90, 0.25), (205_000, 0.75)]}.items():
        d = tmp_path / name
        d.mkdir()
        rows = [{"env_steps": s, "eval": {"5m": {"win_rate": w, "return": 20 * w}}} for s, w in points]
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    md = compare_curves_markdown([tmp_path / "a", tmp_path / "b"], every=100_000)
    assert "| >= env steps | a | b |" in md
    assert "| 0 | 0.00 (0.0) | 0.25 (5.0) |" in md
    assert "| 100,000 | 0.50 (10.0) | - |" in md  # b has no evaluation in [100k, 200k)
    assert "| 200,000 | 1.00 (20.0) | 0.75 (15.0) |" in md
    assert "| last | 1.00 (20.0) at 250,000 | 0.75 (15.0) at 205,000 |" in md


def test_curves_by_each_tasks_own_steps(tmp_path):
    """--own-steps: rows count a task's own env steps (runs that share their budget differently)."""
    import json

    from mcrr_core.report import compare_curves_markdown

    runs = {
        "even": [(100_000, 50_000, 0.0), (200_000, 100_000, 0.5)],  # (env steps, task steps, win)
        "more": [(100_000, 80_000, 0.25), (200_000, 160_000, 0.75)],
    }
    for name, points in runs.items():
        (tmp_path / name).mkdir()
        rows = [
            {"env_steps": s, "task_steps": {"5m_vs_6m": own}, "eval": {"5m_vs_6m": {"win_rate": w, "return": 20 * w}}}
            for s, own, w in points
        ]
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    md = compare_curves_markdown([tmp_path / "even", tmp_path / "more"], every=100_000, own_steps=True)
    assert "| >= env steps of the task | even | more |" in md
    assert "| 0 | 0.00 (0.0) | 0.25 (5.0) |" in md
    assert "| 100,000 | 0.50 (10.0) | 0.75 (15.0) |" in md
    assert "| last | 0.50 (10.0) at 100,000 | 0.75 (15.0) at 160,000 |" in md


def test_updet_columns_are_best_and_mean_over_single_source_runs():
    """UPDeT-b / UPDeT-m (paper): per task, the best and the mean over the source tasks that
    single-source updet runs were trained on, after averaging seeds of one source task."""
    from mcrr_core.report import comparison_markdown

    def rows(name, variant, sources, seed, rates):
        return [
            {
                "checkpoint": name,
                "name": name,
                "variant": variant,
                "series": "M",
                "training_seed": seed,
                "sources": sources,
                "env_steps": 500_000,
                "task": t,
                "win_rate": w,
                "win_rate_std": 0.0,
                "kind": "source" if t in sources.split(",") else "unseen",
            }
            for t, w in rates.items()
        ]

    results = (
        rows("m", "mcrr", "5m,8m_vs_9m", 0, {"5m": 1.0, "8m_vs_9m": 0.5, "3m": 0.9})
        + rows("u5a", "updet", "5m", 0, {"5m": 0.8, "8m_vs_9m": 0.0, "3m": 0.6})
        + rows("u5b", "updet", "5m", 1, {"5m": 1.0, "8m_vs_9m": 0.2, "3m": 0.2})
        + rows("u8", "updet", "8m_vs_9m", 0, {"5m": 0.1, "8m_vs_9m": 0.7, "3m": 0.0})
    )
    by_task = {r["task"]: r for r in build_tables(results)["M"]}
    assert by_task["8m_vs_9m"]["split"] == "source"  # the multi-task run's split
    assert by_task["3m"]["updet-b"] == "0.40±0.00"  # max(mean(0.6, 0.2), 0.0)
    assert by_task["3m"]["updet-m"] == "0.20±0.20"  # mean and spread over 2 sources
    assert by_task["5m"]["updet-b"] == "0.90±0.00"
    assert by_task["5m"]["updet-b (paper)"] == paper_numbers()[("M", "5m")]["UPDeT-b"]
    assert by_task["5m"]["updet-m (paper)"] == paper_numbers()[("M", "5m")]["UPDeT-m"]
    assert "refil" not in by_task["5m"]
    md = comparison_markdown(results)
    assert "| updet-b | 3 | 0.40±0.00 |" in md and "| updet-m | 3 | 0.20±0.00 |" in md
    # updet runs alone: rows follow the paper's split of the series
    alone = {r["task"]: r["split"] for r in build_tables([r for r in results if r["variant"] == "updet"])["M"]}
    assert alone["8m_vs_9m"] == "source" and alone["3m"] == "unseen"


def test_runs_trained_with_other_settings_are_compared_not_averaged_as_seeds():
    """Two seeds of mcrr plus a td_lambda trial: the trial gets its own column, named by the
    field it changes; seeds (and fields such as run.name) do not split a method."""
    from mcrr_core.learn.config import TrainConfig
    from mcrr_core.report import comparison_markdown, label_methods, run_setting

    def run(name, seed, win, lam=0.0):
        cfg = TrainConfig()
        cfg.run.name, cfg.run.seed, cfg.train.td_lambda = name, seed, lam
        return [
            {
                "checkpoint": name,
                "name": name,
                "variant": "mcrr",
                "series": "M",
                "training_seed": seed,
                "env_steps": 1000,
                "task": t,
                "kind": kind,
                "win_rate": win,
                "win_rate_std": 0.0,
                "setting": run_setting(cfg),
            }
            for t, kind in (("5m", "source"), ("3m", "unseen"))
        ]

    results = run("lam", 0, 0.9, lam=0.6) + run("s0", 0, 0.4) + run("s1", 1, 0.6)
    label_methods(results)
    assert {r["checkpoint"]: r["method"] for r in results} == {
        "s0": "mcrr",
        "s1": "mcrr",
        "lam": "mcrr (train.td_lambda=0.6)",
    }
    table = build_tables(results)["M"]
    assert list(table[0]) == ["series", "split", "task", "mcrr", "mcrr (paper)", "mcrr (train.td_lambda=0.6)"]
    assert table[0]["mcrr"] == "0.50±0.10 (2 runs)" and table[0]["mcrr (train.td_lambda=0.6)"] == "0.90±0.00"
    md = comparison_markdown(results)
    assert "| mcrr | 2 | 0.50±0.10 |" in md and "| mcrr (train.td_lambda=0.6) | 1 | 0.90±0.00 | - |" in md
    assert "| lam | mcrr (train.td_lambda=0.6) | 0 |" in md


def test_curves_can_show_values_against_returns(tmp_path):
    """--values: each cell is the evaluation's first-step Q_tot / discounted return, with '!'
    where the value is above 1.1 x the return bound, '-' for records that stored no values."""
    import json

    from mcrr_core.report import compare_curves_markdown, learning_curves_markdown

    ev = lambda q, g: {
        "5m": {"win_rate": 0.5, "return": 10.0, "q_tot_start": q, "discounted_return": g, "return_bound": 20.0}
    }
    rows = [
        {"env_steps": 100, "eval": {"5m": {"win_rate": 0.0, "return": 0.0}}},  # an old record
        {"env_steps": 100_000, "eval": ev(9.5, 9.3)},
        {"env_steps": 200_000, "eval": ev(23.0, 1.5)},
    ]
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    md = learning_curves_markdown(tmp_path / "a", every=100_000, values=True)
    assert "| 100 | - | - |" in md
    assert "| 100,000 | 9.5 / 9.3 | - |" in md and "| 200,000 | 23.0! / 1.5 | - |" in md
    md = compare_curves_markdown([tmp_path / "a", tmp_path / "b"], every=100_000, values=True)
    assert md.startswith("5m: first-step Q_tot / discounted return\n")
    assert "| last | 23.0! / 1.5 at 200,000 | 23.0! / 1.5 at 200,000 |" in md


def test_curves_mean_over_each_interval(tmp_path):
    """--mean: a cell is the mean of the interval's evaluations, with their count, for one run
    and side by side; values average too."""
    import json

    from mcrr_core.report import compare_curves_markdown, learning_curves_markdown

    for name, points in {
        "a": [(50_000, 0.0, 4.0), (150_000, 0.25, 8.0), (180_000, 0.75, 10.0)],
        "b": [(120_000, 1.0, 20.0)],
    }.items():
        (tmp_path / name).mkdir()
        rows = [
            {
                "env_steps": s,
                "losses": {"q_tot": q},
                "eval": {
                    "5m": {
                        "win_rate": w,
                        "return": 20 * w,
                        "q_tot_start": q,
                        "discounted_return": q / 2,
                        "return_bound": 20.0,
                    }
                },
            }
            for s, w, q in points
        ]
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    md = learning_curves_markdown(tmp_path / "a", every=100_000, mean=True)
    assert "| 0-100,000 | 0.00 (0.0) [1] | 4.0 |" in md
    assert "| 100,000-200,000 | 0.50 (10.0) [2] | 10.0 |" in md  # (0.25 + 0.75) / 2, last update's Q_tot
    assert "| 180,000 (last) | 0.75 (15.0) [1] | 10.0 |" in md
    md = compare_curves_markdown([tmp_path / "a", tmp_path / "b"], every=100_000, mean=True)
    assert "mean over each interval's evaluations" in md and "| env steps | a | b |" in md
    assert "| 0-100,000 | 0.00 (0.0) [1] | - |" in md
    assert "| 100,000-200,000 | 0.50 (10.0) [2] | 1.00 (20.0) [1] |" in md
    md = compare_curves_markdown([tmp_path / "a", tmp_path / "b"], every=100_000, mean=True, values=True)
    assert "| 100,000-200,000 | 9.0 / 4.5 [2] | 20.0 / 10.0 [1] |" in md
    first = compare_curves_markdown([tmp_path / "a", tmp_path / "b"], every=100_000)
    assert "| 100,000 | 0.25 (5.0) | 1.00 (20.0) |" in first  # without --mean: the first one


def test_curves_read_a_variant_map_as_the_task_it_varies(tmp_path):
    """--same-task VARIANT=TASK: a run on a map file's variant (e.g. 5m_vs_6m with collisions)
    shares the table of the paper task, by its own steps too; a bad pair names what is expected."""
    import json

    from mcrr_core.report import compare_curves_markdown, parse_same_task

    variant = "examples/maps/unit_separation.toml:5m_vs_6m_sep"
    for name, task in {"plain": "5m_vs_6m", "sep": variant}.items():
        (tmp_path / name).mkdir()
        rows = [
            {
                "env_steps": 200_000,
                "task_steps": {task: 100_000, "5m": 100_000},
                "eval": {
                    task: {"win_rate": 0.5 if name == "sep" else 0.0, "return": 10.0},
                    "5m": {"win_rate": 1.0, "return": 20.0},
                },
            }
        ]
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    runs = [tmp_path / "plain", tmp_path / "sep"]
    md = compare_curves_markdown(
        runs, every=100_000, own_steps=True, same_task=parse_same_task([f"{variant}=5m_vs_6m"])
    )
    assert f"5m_vs_6m (with {variant} read as 5m_vs_6m): greedy win rate" in md
    assert "| 100,000 | 0.00 (10.0) | 0.50 (10.0) |" in md
    assert md.count("\n5m: ") + md.startswith("5m: ") == 1  # the untouched task keeps its table
    apart = compare_curves_markdown(runs, every=100_000, own_steps=True)
    assert f"{variant}: greedy win rate" in apart and "| 100,000 | - | 0.50 (10.0) |" in apart
    with pytest.raises(ValueError, match="expected VARIANT=TASK"):
        parse_same_task(["5m_vs_6m_sep"])


def test_a_diverged_checkpoints_own_log_is_judged_collapsed_and_diverged(diverged_5m, healthy_5m):
    """The report reads a checkpoint's metric log as the loader returns it: the planted log of
    a diverging run (win rate 0.9 -> 0.0, first-step Q_tot 15 -> 24 -> 65 against a bound of
    20) is collapsed, with values above the bound from its third evaluation (3,000 env steps);
    a checkpoint saved without evaluations gives nothing to judge."""
    from mcrr_core.checkpoint import load_checkpoint
    from mcrr_core.report import collapsed, training_eval_summary

    summary = training_eval_summary(load_checkpoint(diverged_5m).metrics)
    assert summary["train_eval_best"] == pytest.approx(0.9) and summary["train_eval_last"] == 0.0
    assert collapsed(summary) and summary["train_values_diverged_step"] == 3000
    assert training_eval_summary(load_checkpoint(healthy_5m).metrics) == {}
