"""Curves of the report: learning curves of runs from their metric logs (`mcrr curves`), and
the fine-tuning section from `mcrr finetune`'s curves.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..learn.evaluation import value_above_bound
from ..metrics_log import read_evaluations


def finetune_markdown(curves_path: str | Path) -> str:
    """The fine-tuning section of the report (paper Figure 2) from ``mcrr finetune``'s
    curves.json: greedy win rate per evaluation for each arm, then a summary per arm."""
    path = Path(curves_path)
    try:
        data = json.loads(path.read_text())
        task, curves = data["task"], {k: [(int(s), float(w)) for s, w in v] for k, v in data["curves"].items()}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a curves.json written by `mcrr finetune` ({e})") from None
    arms = list(curves)
    out = [
        f"### Fine-tuning on {task} (paper Figure 2)\n",
        f"From `{data.get('checkpoint', '?')}`; curves from `{path}`"
        + "".join(f", plot `{p}`" for p in (path.with_name("curves.svg"), path.with_name("curves.html")) if p.exists())
        + (f"; the initialised arm explored at epsilon {data['init_epsilon']}" if "init_epsilon" in data else "")
        + ". Each arm is evaluated (greedy) at the first iteration boundary after every interval, "
        "so its step counts are its own.\n",
        "| evaluation | " + " | ".join(f"{a}: env steps | {a}: win rate" for a in arms) + " |",
        "|---|" + "---|---|" * len(arms),
    ]
    for i in range(max(len(v) for v in curves.values())):
        cells = []
        for a in arms:
            pts = curves[a]
            cells += [f"{pts[i][0]:,}", f"{pts[i][1]:.2f}"] if i < len(pts) else ["", ""]
        out.append(f"| {i} | " + " | ".join(cells) + " |")
    out += ["", "| arm | final win rate | mean over the curve | first evaluation >= 0.5 |", "|---|---|---|---|"]
    for a in arms:
        pts = curves[a]
        first = next((f"{s:,} steps" for s, w in pts if w >= 0.5), "never")
        out.append(f"| {a} | {pts[-1][1]:.2f} | {np.mean([w for _, w in pts]):.2f} | {first} |")
    out.append("")
    return "\n".join(out)


def read_curve(run_dir: str | Path) -> tuple[list[str], list[dict]]:
    """(source tasks in the run's order, evaluation records) of a run's or checkpoint's metrics.jsonl."""
    return read_evaluations(run_dir)


def record_steps(record: dict, task: str | None = None) -> int | None:
    """A record's env steps over all tasks, or with ``task`` that task's own (None if unrecorded)."""
    return record["env_steps"] if task is None else record.get("task_steps", {}).get(task)


def group_per_interval(records: list[dict], every: int, task: str | None = None) -> dict[int, list[dict]]:
    """interval index k -> the evaluations at or after k * every and before (k+1) * every, in
    order, counting all env steps, or, with ``task``, that task's own env steps (task_steps)."""
    groups: dict[int, list[dict]] = {}
    for r in records:
        steps = record_steps(r, task)
        if steps is not None:
            groups.setdefault(steps // every, []).append(r)
    return groups


MEANED_FIELDS = ("win_rate", "return", "q_tot_start", "discounted_return")


def mean_result(records: list[dict], task: str) -> dict | None:
    """The mean of several evaluations of one task (MEANED_FIELDS that all of them hold), with
    'evaluations': how many; None if none of the records evaluated the task."""
    results = [r["eval"][task] for r in records if task in r["eval"]]
    if not results:
        return None
    mean = {k: sum(x[k] for x in results) / len(results) for k in MEANED_FIELDS if all(k in x for x in results)}
    if all("return_bound" in x for x in results):
        mean["return_bound"] = max(x["return_bound"] for x in results)
    mean["evaluations"] = len(results)
    return mean


def _result_cell(result: dict | None, values: bool = False) -> str:
    """'win rate (mean return)' of one task's evaluation, or with ``values`` 'first-step Q_tot /
    discounted return' (a '!' where the value is above the return bound); '-' for none. A mean
    of several evaluations (mean_result) ends in '[their count]'."""
    if result is None or (
        values and "q_tot_start" not in result
    ):  # a record without first-step values cannot be judged
        return "-"
    if values:
        mark = "!" if value_above_bound(result) else ""
        cell = f"{result['q_tot_start']:.1f}{mark} / {result['discounted_return']:.1f}"
    else:
        cell = f"{result['win_rate']:.2f} ({result['return']:.1f})"
    return cell + (f" [{result['evaluations']}]" if "evaluations" in result else "")


def _curve_cell(record: dict | None, task: str, values: bool = False) -> str:
    """_result_cell of one evaluation record on a task; '-' where the record has none."""
    return _result_cell(None if record is None else record["eval"].get(task), values)


def _interval_cell(group: list[dict] | None, task: str, values: bool, mean: bool) -> str:
    """An interval's cell: its first evaluation, or with ``mean`` the mean of all of them."""
    if not group:
        return "-"
    return _result_cell(mean_result(group, task), values) if mean else _curve_cell(group[0], task, values)


def _interval_label(k: int, every: int, mean: bool) -> str:
    return f"{k * every:,}-{(k + 1) * every:,}" if mean else f"{k * every:,}"


def _curve_title(values: bool, mean: bool = False) -> str:
    title = "first-step Q_tot / discounted return" if values else "greedy win rate (mean return)"
    return title + (", mean over each interval's evaluations [how many]" if mean else "")


def learning_curves_markdown(
    run_dir: str | Path, every: int = 100_000, values: bool = False, mean: bool = False
) -> str:
    """Greedy win rate (and mean return) per source task against env steps, from a run's or a
    checkpoint's metrics.jsonl: the first evaluation at or after each multiple of ``every``,
    and the last one; then the mean Q_tot of the last update (the sign of a diverging value).
    values: each cell is the evaluation's first-step Q_tot against its discounted return.
    mean: a row per interval of ``every`` steps, each cell the mean of the interval's evaluations
    (one evaluation of 32 episodes moves by about 1 in return from the next), and the Q_tot of
    its last update."""
    tasks, records = read_curve(run_dir)
    rows = [
        (_interval_label(k, every, True) if mean else f"{group[0]['env_steps']:,}", group)
        for k, group in group_per_interval(records, every).items()
    ]
    if mean or rows[-1][1][0] is not records[-1]:
        rows.append((f"{records[-1]['env_steps']:,}" + (" (last)" if mean else ""), [records[-1]]))
    out = ["| env steps | " + " | ".join(tasks) + " | Q_tot |", "|---|" + "---|" * (len(tasks) + 1)]
    for label, group in rows:
        q_tot = group[-1 if mean else 0].get("losses", {}).get("q_tot")
        out.append(
            f"| {label} | "
            + " | ".join(_interval_cell(group, t, values, mean) for t in tasks)
            + f" | {'-' if q_tot is None else f'{q_tot:.1f}'} |"
        )
    return "\n".join(out) + "\n"


def parse_same_task(pairs: list[str]) -> dict[str, str]:
    """`mcrr curves --same-task VARIANT=TASK` arguments -> {variant task name: task it is read as}."""
    same = {}
    for pair in pairs:
        variant, sep, task = pair.rpartition("=")
        if not sep or not variant or not task:
            raise ValueError(
                f"--same-task {pair!r}: expected VARIANT=TASK, e.g. "
                "examples/maps/unit_separation.toml:5m_vs_6m_sep=5m_vs_6m"
            )
        same[variant] = task
    return same


def rename_tasks(tasks: list[str], records: list[dict], same: dict[str, str]) -> tuple[list[str], list[dict]]:
    """A curve (read_curve) with each task in ``same`` read as the task it names, in its
    evaluations and its own step counts; the records themselves are left as they were."""
    if not same:
        return tasks, records
    renamed = [
        dict(
            r,
            eval={same.get(t, t): v for t, v in r["eval"].items()},
            task_steps={same.get(t, t): n for t, n in r.get("task_steps", {}).items()},
        )
        for r in records
    ]
    return list(dict.fromkeys(same.get(t, t) for t in tasks)), renamed


def compare_curves_markdown(
    run_dirs: list[str | Path],
    every: int = 200_000,
    own_steps: bool = False,
    values: bool = False,
    mean: bool = False,
    same_task: dict[str, str] | None = None,
) -> str:
    """Several runs side by side: one table per source task, a row per multiple of ``every``
    (each run's first evaluation in that interval) and a last row with each run's last one.
    own_steps: rows count each task's own env steps, for runs that share their budget
    differently between the tasks (train.task_repeats). values, mean: as in learning_curves_markdown.
    same_task: {variant: task}: a run's variant map (e.g. a map file's 5m_vs_6m with collisions)
    shares the table of the task it names, and the table's title says so."""
    same = same_task or {}
    curves = {Path(d).name: rename_tasks(*read_curve(d), same) for d in run_dirs}
    tasks = list(dict.fromkeys(t for ts, _ in curves.values() for t in ts))
    steps_name = "env steps of the task" if own_steps else "env steps"
    out = []
    for task in tasks:
        counted = task if own_steps else None
        groups = {name: group_per_interval(records, every, counted) for name, (_, records) in curves.items()}
        marks = sorted({k for g in groups.values() for k in g})
        variants = [v for v, t in same.items() if t == task]
        read_as = f" (with {', '.join(variants)} read as {task})" if variants else ""
        out.append(f"{task}{read_as}: {_curve_title(values, mean)}\n")
        out.append(f"| {steps_name if mean else '>= ' + steps_name} | " + " | ".join(curves) + " |")
        out.append("|---|" + "---|" * len(curves))
        for k in marks:
            out.append(
                f"| {_interval_label(k, every, mean)} | "
                + " | ".join(_interval_cell(groups[n].get(k), task, values, mean) for n in curves)
                + " |"
            )
        last = []
        for _, records in curves.values():
            steps = record_steps(records[-1], counted)
            last.append(_curve_cell(records[-1], task, values) + ("" if steps is None else f" at {steps:,}"))
        out.append("| last | " + " | ".join(last) + " |")
        out.append("")
    return "\n".join(out)
