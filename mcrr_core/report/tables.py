"""The report's tables: win rates in the layout of the paper's Tables 1-3 with the paper's
numbers beside ours, and per series the methods compared over their training runs."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..atomic_io import write_text_atomic
from ..env.maps import maps_of_series
from ..learn.evaluation import COLLAPSE_FRACTION
from .runs import collapsed, method_of
from .statistics import PAPER_ORDERING, ordering_verdict

PAPER_TABLES = Path(__file__).resolve().parent.parent / "data" / "paper_tables.csv"


PAPER_COLUMN = {
    "mcrr": "Our",
    "no_role": "w/o Role",
    "mattar": "MATTAR",
    "refil": "REFIL",
    "updet-b": "UPDeT-b",
    "updet-m": "UPDeT-m",
}


# Table columns. updet checkpoints are single-source runs: their column pair is the best
# (updet-b) and the mean (updet-m) over the source tasks they were trained on (the paper's
# UPDeT-b / UPDeT-m), after averaging training seeds of the same source task.
METHOD_ORDER = ("mcrr", "no_role", "mattar", "qmix", "refil", "updet-b", "updet-m")


UPDET_REDUCTION = {"updet-b": max, "updet-m": lambda values: float(np.mean(values))}


def _in_method_order(methods) -> list[str]:
    """METHOD_ORDER, each variant followed by its trials ('mcrr (...)') in the order given."""
    methods = list(dict.fromkeys(methods))
    ordered = []
    for base in METHOD_ORDER:
        ordered += [m for m in methods if m == base] + [m for m in methods if m.startswith(base + " (")]
    return ordered


def paper_numbers() -> dict[tuple[str, str], dict[str, str]]:
    """(series, task) -> {paper column: 'mean±spread'}; from the paper's tables (transcribed)."""
    rows = [line for line in PAPER_TABLES.read_text().splitlines() if not line.startswith("#")]
    return {(r["series"], r["task"]): r for r in csv.DictReader(rows)}


def _fmt(mean, std) -> str:
    return "n/a" if mean is None else f"{mean:.2f}±{std:.2f}"


def _column_values(rs: list[dict], method: str, task: str) -> list[dict]:
    """The evaluations behind one cell: the runs of a variant (seeds), or for updet-b/-m one
    value per source task (its seeds averaged), reduced to a single best or mean value."""
    if method not in UPDET_REDUCTION:
        return [r for r in rs if method_of(r) == method and r["task"] == task and r["win_rate"] is not None]
    by_source: dict[str, list[float]] = {}
    for r in rs:
        if method_of(r) == "updet" and r["task"] == task and r["win_rate"] is not None:
            by_source.setdefault(r.get("sources", r["checkpoint"]), []).append(r["win_rate"])
    if not by_source:
        return []
    per_source = [float(np.mean(v)) for v in by_source.values()]
    spread = float(np.std(per_source)) if method == "updet-m" else 0.0
    return [
        {
            "win_rate": UPDET_REDUCTION[method](per_source),
            "win_rate_std": spread,
            "note": f"over {len(per_source)} source task(s)",
        }
    ]


def _methods_present(rs: list[dict]) -> list[str]:
    # updet runs show only as updet-b / updet-m, made of the runs with the most common setting
    methods = [method_of(r) for r in rs if r["variant"] != "updet"]
    methods += list(UPDET_REDUCTION) if any(method_of(r) == "updet" for r in rs) else []
    return _in_method_order(methods)


def _task_splits(series: str, rs: list[dict]) -> dict[str, str]:
    """task -> "source" | "unseen": as the multi-task runs of the report were trained; for a
    report of single-source updet runs alone, the paper's split of the series' maps (each such
    run would call the other source tasks unseen)."""
    kinds = {r["task"]: r["kind"] for r in rs if r["variant"] != "updet"}
    if not kinds:
        kinds = {m.name: m.paper_role for m in maps_of_series(series) if m.paper_role}
    for r in rs:
        kinds.setdefault(r["task"], r["kind"])
    return kinds


def build_tables(results: list[dict]) -> dict[str, list[dict]]:
    """series -> rows (one per task: split, task, then per method ours and paper)."""
    paper = paper_numbers()
    tables = {}
    for series in sorted({r["series"] for r in results}):
        rs = [r for r in results if r["series"] == series]
        methods = _methods_present(rs)
        # several runs of one variant (seeds): mean of their means, spread over runs
        rows = []
        task_order = [m.name for m in maps_of_series(series)]
        kinds = _task_splits(series, rs)
        for split in ("source", "unseen"):
            for task in [t for t in task_order if kinds.get(t) == split]:
                row = {"series": series, "split": split, "task": task}
                for m in methods:
                    vals = _column_values(rs, m, task)
                    if not vals:
                        row[m] = "n/a"
                    elif len(vals) == 1:
                        row[m] = _fmt(vals[0]["win_rate"], vals[0]["win_rate_std"])
                    else:
                        means = np.array([v["win_rate"] for v in vals])
                        row[m] = _fmt(means.mean(), means.std()) + f" ({len(vals)} runs)"
                    if m not in METHOD_ORDER:  # a trial of a variant: the paper has no column for it
                        continue
                    col = PAPER_COLUMN.get(m)
                    ref = paper.get((series, task), {})
                    value = ref.get(col, "-") if col else "-"
                    if value != "-" and ref.get("split") != split:
                        value += f" (paper: {ref.get('split')})"
                    row[f"{m} (paper)"] = value
                rows.append(row)
        tables[series] = rows
    return tables


def _paper_mean(series: str, split: str, column: str) -> float | None:
    """Mean over a split's tasks of the paper's numbers in one column (None if any is missing)."""
    values = []
    for (s, _task), row in paper_numbers().items():
        if s == series and row.get("split") == split:
            value = row.get(column, "-")
            if value in ("-", ""):
                return None
            values.append(float(value.split("±")[0]))
    return float(np.mean(values)) if values else None


def run_means(results: list[dict]) -> list[tuple[dict, dict]]:
    """One entry per checkpoint: (its first result row, {split: (mean win rate or None,
    tasks evaluated, tasks of the split)})."""
    out = []
    for ckpt in dict.fromkeys(r["checkpoint"] for r in results):
        mine = [r for r in results if r["checkpoint"] == ckpt]
        means = {}
        for split in ("source", "unseen"):
            vals = [r["win_rate"] for r in mine if r["kind"] == split and r["win_rate"] is not None]
            means[split] = (float(np.mean(vals)) if vals else None, len(vals), sum(r["kind"] == split for r in mine))
        out.append((mine[0], means))
    return out


def _updet_unseen_means(series: str, rs: list[dict], runs: dict[str, int]) -> dict[str, list[float]]:
    """updet-b / updet-m: the mean over the series' unseen tasks of the per-task best / mean over
    single-source updet runs (only when every unseen task has them); records their run count."""
    updet_runs = {r["checkpoint"] for r in rs if method_of(r) == "updet"}
    unseen = [t for t, kind in _task_splits(series, rs).items() if kind == "unseen"]
    out = {}
    for m in UPDET_REDUCTION if updet_runs and unseen else ():
        cells = [_column_values(rs, m, t) for t in unseen]
        if all(cells):
            out[m] = [float(np.mean([c[0]["win_rate"] for c in cells]))]
            runs[m] = len(updet_runs)
    return out


def comparison_markdown(results: list[dict]) -> str:
    """Per series: each run's mean source and unseen win rate, the methods' means over their
    training runs beside the paper's, and whether the paper's ordering holds here."""
    out = []
    for series in sorted({r["series"] for r in results}):
        per_run = run_means([r for r in results if r["series"] == series])
        out.append(f"### {series} series: methods compared\n")
        out.append(
            "| run | method | training seed | env steps | mean source win rate | mean unseen win rate "
            "| training evaluations (mean source): best at env steps, last |"
        )
        out.append("|---|---|---|---|---|---|---|")
        by_method, budgets = {}, set()
        kept = {}  # by_method without the runs that collapsed late in training
        late = []  # the names of those runs
        for first, means in per_run:
            is_collapsed = collapsed(first)
            if is_collapsed:
                late.append(first["name"])
            cells = []
            for split in ("source", "unseen"):
                mean, n, total = means[split]
                cells.append(
                    "n/a" if mean is None else f"{mean:.2f}" + ("" if n == total else f" ({n} of {total} tasks)")
                )
            steps = f"{first['env_steps']:,}" if first.get("env_steps") else "?"
            training = (
                "-"
                if first.get("train_eval_best") is None
                else f"{first['train_eval_best']:.2f} at {first['train_eval_best_step']:,}, {first['train_eval_last']:.2f}"
                + (" (collapsed)" if is_collapsed else "")
                + (
                    f" (values above the return bound from {first['train_values_diverged_step']:,})"
                    if first.get("train_values_diverged_step") is not None
                    else ""
                )
            )
            out.append(
                f"| {first['name']} | {method_of(first)} | {first.get('training_seed', '?')} | {steps} | "
                + " | ".join(cells)
                + f" | {training} |"
            )
            mean, n, total = means["unseen"]
            # only runs with every unseen task evaluated; updet runs count through updet-b/-m
            if mean is not None and n == total and first["variant"] != "updet":
                by_method.setdefault(method_of(first), []).append(mean)
                if not is_collapsed:
                    kept.setdefault(method_of(first), []).append(mean)
                if method_of(first) in PAPER_ORDERING:
                    budgets.add(first.get("env_steps"))
        if late:
            out.append("")
            out.append(
                f"Collapsed late in training (last training evaluation below {COLLAPSE_FRACTION:.0%} of "
                f"the best; the table evaluates the last weights, as for every run): {', '.join(late)}."
            )
        runs = {m: len(v) for m, v in by_method.items()}
        by_method.update(_updet_unseen_means(series, [r for r in results if r["series"] == series], runs))
        out.append("")
        if not by_method:
            continue
        out.append("| method | training runs | mean unseen win rate (± over runs) | paper (mean of its unseen rows) |")
        out.append("|---|---|---|---|")
        for m in _in_method_order(by_method):
            v = np.array(by_method[m])
            paper = _paper_mean(series, "unseen", PAPER_COLUMN[m]) if m in PAPER_COLUMN else None
            out.append(
                f"| {m} | {runs[m]} | {v.mean():.2f}±{v.std():.2f} | "
                + ("-" if paper is None else f"{paper:.2f}")
                + " |"
            )
        out.append("")
        verdict = ordering_verdict(by_method, budgets)
        if verdict:
            out.append(verdict)
        if late and any(m in kept for m in PAPER_ORDERING):
            without = ordering_verdict(kept, budgets)
            if without:
                out.append(f"Without {', '.join(late)}: " + without[0].lower() + without[1:])
    return "\n".join(out)


def to_markdown(tables: dict[str, list[dict]]) -> str:
    out = []
    for series, rows in tables.items():
        if not rows:
            continue
        cols = list(rows[0])
        out.append(f"### {series} series\n")
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "---|" * len(cols))
        for r in rows:
            out.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
        out.append("")
    return "\n".join(out)


def write_csv(tables: dict[str, list[dict]], path: str | Path) -> None:
    rows = [r for rs in tables.values() for r in rs]
    cols = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    out = io.StringIO(newline="")
    w = csv.DictWriter(out, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(path, out.getvalue())
