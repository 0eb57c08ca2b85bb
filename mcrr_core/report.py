"""`mcrr report RUN_DIRS...`: win rates of checkpoints on every source and unseen task of their
series, in the layout of the paper's Tables 1-3, with the paper's numbers beside ours.

Evaluations are cached in a JSON file keyed by the checkpoint's weights hash, task, episodes
and seeds, so a report re-reads what it already measured.
"""
from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.stats import t as student_t

from .atomic_io import write_json_atomic
from .env.maps import maps_of_series
from .learn.evaluation import (COLLAPSE_FRACTION, evaluate_checkpoint, fell_below_best, mean_win_rate,
                              value_above_bound, values_above_bound)
from .learn.loading import load_trained

PAPER_TABLES = Path(__file__).with_name("data") / "paper_tables.csv"
PAPER_COLUMN = {"mcrr": "Our", "no_role": "w/o Role", "mattar": "MATTAR", "refil": "REFIL",
                "updet-b": "UPDeT-b", "updet-m": "UPDeT-m"}
# Table columns. updet checkpoints are single-source runs: their column pair is the best
# (updet-b) and the mean (updet-m) over the source tasks they were trained on (the paper's
# UPDeT-b / UPDeT-m), after averaging training seeds of the same source task.
METHOD_ORDER = ("mcrr", "no_role", "mattar", "qmix", "refil", "updet-b", "updet-m")
UPDET_REDUCTION = {"updet-b": max, "updet-m": lambda values: float(np.mean(values))}


# Config fields in which runs of one method may differ and still count as its seeds; runs of a
# variant that differ in any other field are a method of their own (a hyperparameter trial).
NOT_A_SETTING = {"run.name", "run.seed", "run.total_env_steps", "run.threads", "run.variant",
                 "task_rep.cache_dir", "train.eval_interval_steps", "train.eval_episodes",
                 "train.save_interval_steps", "train.save_buffers", "train.resume_exact"}


def run_setting(cfg) -> dict[str, str]:
    """'section.field' -> JSON value of the config fields that define a method (not NOT_A_SETTING;
    for updet not its source task either: UPDeT-b/-m are made of single-source runs)."""
    skip = NOT_A_SETTING | ({"run.source_tasks"} if cfg.run.variant == "updet" else set())
    return {f"{section}.{name}": json.dumps(value) for section, fields in asdict(cfg).items()
            for name, value in fields.items() if f"{section}.{name}" not in skip}


def label_methods(results: list[dict]) -> None:
    """Sets r["method"]: the variant, or, for runs of a variant whose setting differs from the
    variant's most common one in the report (the first on a tie), the variant and the fields it
    changes, e.g. 'mcrr (train.td_lambda=0.6)': such runs are compared, not averaged as seeds."""
    settings: dict[tuple, dict[str, dict]] = {}
    for r in results:
        if "setting" in r:
            settings.setdefault((r["series"], r["variant"]), {}).setdefault(r["checkpoint"], r["setting"])
    labels = {}
    for (_series, variant), by_run in settings.items():
        groups: dict[tuple, list[str]] = {}
        for run, setting in by_run.items():
            groups.setdefault(tuple(sorted(setting.items())), []).append(run)
        reference = dict(max(groups, key=lambda g: len(groups[g])))
        for group, runs in groups.items():
            changed = [f"{k}={v}" for k, v in group if reference.get(k) != v]
            for run in runs:
                labels[run] = f"{variant} ({', '.join(changed)})" if changed else variant
    for r in results:
        r["method"] = labels.get(r["checkpoint"], r["variant"])


def _method(r: dict) -> str:
    return r.get("method", r["variant"])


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


def _cache_key(loaded, task, episodes, seeds) -> str:
    sha = loaded.checkpoint.manifest.get("files", {}).get("weights.safetensors", {}).get("sha256", "")
    return f"{sha}:{task}:{episodes}:{','.join(map(str, seeds))}"


def training_eval_summary(metrics: list[dict] | None) -> dict:
    """From a checkpoint's metric log (its parsed metrics.jsonl, ``Checkpoint.metrics``): the best
    mean greedy source win rate over its training evaluations, where it was reached, and the
    last one ({} if the run has no evaluations); and, if an evaluation found a first-step Q_tot
    above the largest episode return (values_above_bound), the first step where one did."""
    records = [r for r in metrics or () if r.get("eval")]
    if not records:
        return {}
    tasks = list(records[-1]["eval"])
    means = [(mean_win_rate({t: r["eval"][t] for t in tasks if t in r["eval"]}), r["env_steps"])
             for r in records]
    best, best_step = max(means, key=lambda m: m[0])
    summary = {"train_eval_best": best, "train_eval_best_step": best_step, "train_eval_last": means[-1][0]}
    diverged = [r["env_steps"] for r in records if values_above_bound(r["eval"])]
    if diverged:
        summary["train_values_diverged_step"] = diverged[0]
    return summary


def collapsed(first: dict) -> bool:
    """Whether a run ended far below its best training evaluation (a late collapse)."""
    best, last = first.get("train_eval_best"), first.get("train_eval_last")
    return best is not None and best > 0 and fell_below_best(best, last)


def evaluate_runs(run_dirs, episodes=32, seeds=(0, 1, 2), cache_path=None, log=print) -> list[dict]:
    cache = {}
    if cache_path and Path(cache_path).exists():
        cache = json.loads(Path(cache_path).read_text())
    results = []
    for run in run_dirs:
        loaded = load_trained(run)
        run_fields = {"checkpoint": str(loaded.path), "name": loaded.name, "variant": loaded.cfg.run.variant,
                      "series": loaded.series, "training_seed": loaded.cfg.run.seed,
                      "sources": ",".join(loaded.source_tasks), "setting": run_setting(loaded.cfg),
                      "env_steps": (loaded.checkpoint.provenance or {}).get("steps", {}).get("env_steps"),
                      **training_eval_summary(loaded.checkpoint.metrics)}
        for task in [m.name for m in maps_of_series(loaded.series)]:
            row = dict(run_fields, task=task, kind=loaded.task_kind(task))
            if not loaded.has_task_rep(task):
                results.append(dict(row, win_rate=None, win_rate_std=None, note="not fitted (mcrr transfer)"))
                continue
            key = _cache_key(loaded, task, episodes, seeds)
            if key not in cache:
                log(f"evaluating {loaded.name} on {task} ({episodes} episodes x {len(seeds)} seeds)")
                r = evaluate_checkpoint(loaded, task, episodes=episodes, seeds=seeds)
                cache[key] = {"win_rate": r["win_rate"], "win_rate_std": r["win_rate_std"], "return": r["return"]}
                if cache_path:
                    Path(cache_path).parent.mkdir(parents=True, exist_ok=True)
                    write_json_atomic(cache_path, cache)
            results.append(dict(row, **cache[key]))
    label_methods(results)
    return results


def _fmt(mean, std) -> str:
    return "n/a" if mean is None else f"{mean:.2f}±{std:.2f}"


def _column_values(rs: list[dict], method: str, task: str) -> list[dict]:
    """The evaluations behind one cell: the runs of a variant (seeds), or for updet-b/-m one
    value per source task (its seeds averaged), reduced to a single best or mean value."""
    if method not in UPDET_REDUCTION:
        return [r for r in rs if _method(r) == method and r["task"] == task and r["win_rate"] is not None]
    by_source: dict[str, list[float]] = {}
    for r in rs:
        if _method(r) == "updet" and r["task"] == task and r["win_rate"] is not None:
            by_source.setdefault(r.get("sources", r["checkpoint"]), []).append(r["win_rate"])
    if not by_source:
        return []
    per_source = [float(np.mean(v)) for v in by_source.values()]
    spread = float(np.std(per_source)) if method == "updet-m" else 0.0
    return [{"win_rate": UPDET_REDUCTION[method](per_source), "win_rate_std": spread,
             "note": f"over {len(per_source)} source task(s)"}]


def _methods_present(rs: list[dict]) -> list[str]:
    # updet runs show only as updet-b / updet-m, made of the runs with the most common setting
    methods = [_method(r) for r in rs if r["variant"] != "updet"]
    methods += list(UPDET_REDUCTION) if any(_method(r) == "updet" for r in rs) else []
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
                    if m not in METHOD_ORDER:     # a trial of a variant: the paper has no column for it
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


PAPER_ORDERING = ("mcrr", "no_role", "mattar")   # the paper's claim on unseen tasks: >= in this order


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


def welch_test(a: list[float], b: list[float]) -> tuple[float, float, float] | None:
    """Welch's two-sample t-test of mean(a) - mean(b) over training runs (unequal variances):
    (difference, t, two-sided p), or None with fewer than 2 runs a side or no spread at all."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return None
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)   # squared standard errors
    if va + vb == 0:
        return None
    diff = float(a.mean() - b.mean())
    t = diff / np.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))   # Welch-Satterthwaite
    return diff, float(t), float(2 * student_t.sf(abs(t), dof))


def ordering_verdict(by_method: dict[str, list[float]], budgets: set) -> str | None:
    """Whether the paper's ordering holds on the methods' mean unseen win rates, with caveats."""
    present = [m for m in PAPER_ORDERING if m in by_method]
    if len(present) < 2:
        return None
    means = [float(np.mean(by_method[m])) for m in present]
    verdict = "holds" if all(a >= b for a, b in zip(means, means[1:])) else "does not hold"
    caveats = []
    fewest = min(len(by_method[m]) for m in present)
    if fewest < 3:
        caveats.append(f"only {fewest} training run(s) for some method; the check needs 3 seeds each")
    if len(budgets) > 1 and None not in budgets and max(budgets) > 1.05 * min(budgets):
        caveats.append(f"unequal budgets ({min(budgets):,} to {max(budgets):,} env steps)")
    chain = f"{present[0]} {means[0]:.3f}" + "".join(   # the relation as measured, link by link
        f" {'>=' if a >= b else '<'} {m} {b:.3f}" for m, a, b in zip(present[1:], means, means[1:]))
    tests = []          # is each difference more than seed noise?
    pairs = list(zip(present, present[1:])) + ([(present[0], present[-1])] if len(present) > 2 else [])
    for m_a, m_b in pairs:          # each link, and the two ends (mcrr - mattar)
        result = welch_test(by_method[m_a], by_method[m_b])
        if result:
            diff, t, p = result
            tests.append(f"{m_a} - {m_b} = {diff:+.3f} (Welch t = {t:.2f}, p = {p:.2f}, "
                         f"{len(by_method[m_a])} vs {len(by_method[m_b])} runs"
                         + ("; not significant at 0.05" if p >= 0.05 else "") + ")")
    return (f"Paper's ordering on unseen tasks ({' >= '.join(present)}): **{verdict}** here "
            f"({chain}" + "".join("; " + c for c in caveats) + ").\n"
            + (f"Differences over training runs: {'; '.join(tests)}.\n" if tests else ""))


def _updet_unseen_means(series: str, rs: list[dict], runs: dict[str, int]) -> dict[str, list[float]]:
    """updet-b / updet-m: the mean over the series' unseen tasks of the per-task best / mean over
    single-source updet runs (only when every unseen task has them); records their run count."""
    updet_runs = {r["checkpoint"] for r in rs if _method(r) == "updet"}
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
        out.append("| run | method | training seed | env steps | mean source win rate | mean unseen win rate "
                   "| training evaluations (mean source): best at env steps, last |")
        out.append("|---|---|---|---|---|---|---|")
        by_method, budgets = {}, set()
        kept = {}            # by_method without the runs that collapsed late in training
        late = []            # the names of those runs
        for first, means in per_run:
            is_collapsed = collapsed(first)
            if is_collapsed:
                late.append(first["name"])
            cells = []
            for split in ("source", "unseen"):
                mean, n, total = means[split]
                cells.append("n/a" if mean is None else f"{mean:.2f}" + ("" if n == total else f" ({n} of {total} tasks)"))
            steps = f"{first['env_steps']:,}" if first.get("env_steps") else "?"
            training = ("-" if first.get("train_eval_best") is None else
                        f"{first['train_eval_best']:.2f} at {first['train_eval_best_step']:,}, {first['train_eval_last']:.2f}"
                        + (" (collapsed)" if is_collapsed else "")
                        + (f" (values above the return bound from {first['train_values_diverged_step']:,})"
                           if first.get("train_values_diverged_step") is not None else ""))
            out.append(f"| {first['name']} | {_method(first)} | {first.get('training_seed', '?')} | {steps} | "
                       + " | ".join(cells) + f" | {training} |")
            mean, n, total = means["unseen"]
            # only runs with every unseen task evaluated; updet runs count through updet-b/-m
            if mean is not None and n == total and first["variant"] != "updet":
                by_method.setdefault(_method(first), []).append(mean)
                if not is_collapsed:
                    kept.setdefault(_method(first), []).append(mean)
                if _method(first) in PAPER_ORDERING:
                    budgets.add(first.get("env_steps"))
        if late:
            out.append("")
            out.append(f"Collapsed late in training (last training evaluation below {COLLAPSE_FRACTION:.0%} of "
                       f"the best; the table evaluates the last weights, as for every run): {', '.join(late)}.")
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
            out.append(f"| {m} | {runs[m]} | {v.mean():.2f}±{v.std():.2f} | "
                       + ("-" if paper is None else f"{paper:.2f}") + " |")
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
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)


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
    out = [f"### Fine-tuning on {task} (paper Figure 2)\n",
           f"From `{data.get('checkpoint', '?')}`; curves from `{path}`"
           + "".join(f", plot `{p}`" for p in (path.with_name("curves.svg"), path.with_name("curves.html"))
                     if p.exists())
           + (f"; the initialised arm explored at epsilon {data['init_epsilon']}" if "init_epsilon" in data else "")
           + ". Each arm is evaluated (greedy) at the first iteration boundary after every interval, "
           "so its step counts are its own.\n",
           "| evaluation | " + " | ".join(f"{a}: env steps | {a}: win rate" for a in arms) + " |",
           "|---|" + "---|---|" * len(arms)]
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
    from .atomic_io import read_jsonl
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        raise ValueError(f"{path}: no metrics.jsonl (expected a run directory or a checkpoint)")
    records = [r for r in read_jsonl(path) if r.get("eval")]
    if not records:
        raise ValueError(f"{path}: no evaluation records yet")
    tasks = list(records[-1]["eval"])
    for config in (Path(run_dir) / "config.json", Path(run_dir) / "model" / "config.json"):
        if config.exists():        # the run's own task order (evaluations are stored sorted)
            order = json.loads(config.read_text()).get("source_tasks", [])
            tasks = [t for t in order if t in tasks] + [t for t in tasks if t not in order]
            break
    return tasks, records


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
    if result is None or (values and "q_tot_start" not in result):   # a record without first-step values cannot be judged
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


def learning_curves_markdown(run_dir: str | Path, every: int = 100_000, values: bool = False,
                             mean: bool = False) -> str:
    """Greedy win rate (and mean return) per source task against env steps, from a run's or a
    checkpoint's metrics.jsonl: the first evaluation at or after each multiple of ``every``,
    and the last one; then the mean Q_tot of the last update (the sign of a diverging value).
    values: each cell is the evaluation's first-step Q_tot against its discounted return.
    mean: a row per interval of ``every`` steps, each cell the mean of the interval's evaluations
    (one evaluation of 32 episodes moves by about 1 in return from the next), and the Q_tot of
    its last update."""
    tasks, records = read_curve(run_dir)
    rows = [(_interval_label(k, every, True) if mean else f"{group[0]['env_steps']:,}", group)
            for k, group in group_per_interval(records, every).items()]
    if mean or rows[-1][1][0] is not records[-1]:
        rows.append((f"{records[-1]['env_steps']:,}" + (" (last)" if mean else ""), [records[-1]]))
    out = ["| env steps | " + " | ".join(tasks) + " | Q_tot |", "|---|" + "---|" * (len(tasks) + 1)]
    for label, group in rows:
        q_tot = group[-1 if mean else 0].get("losses", {}).get("q_tot")
        out.append(f"| {label} | " + " | ".join(_interval_cell(group, t, values, mean) for t in tasks)
                   + f" | {'-' if q_tot is None else f'{q_tot:.1f}'} |")
    return "\n".join(out) + "\n"


def parse_same_task(pairs: list[str]) -> dict[str, str]:
    """`mcrr curves --same-task VARIANT=TASK` arguments -> {variant task name: task it is read as}."""
    same = {}
    for pair in pairs:
        variant, sep, task = pair.rpartition("=")
        if not sep or not variant or not task:
            raise ValueError(f"--same-task {pair!r}: expected VARIANT=TASK, e.g. "
                             "examples/maps/unit_separation.toml:5m_vs_6m_sep=5m_vs_6m")
        same[variant] = task
    return same


def rename_tasks(tasks: list[str], records: list[dict], same: dict[str, str]) -> tuple[list[str], list[dict]]:
    """A curve (read_curve) with each task in ``same`` read as the task it names, in its
    evaluations and its own step counts; the records themselves are left as they were."""
    if not same:
        return tasks, records
    renamed = [dict(r, eval={same.get(t, t): v for t, v in r["eval"].items()},
                    task_steps={same.get(t, t): n for t, n in r.get("task_steps", {}).items()}) for r in records]
    return list(dict.fromkeys(same.get(t, t) for t in tasks)), renamed


def compare_curves_markdown(run_dirs: list[str | Path], every: int = 200_000, own_steps: bool = False,
                            values: bool = False, mean: bool = False, same_task: dict[str, str] | None = None) -> str:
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
            out.append(f"| {_interval_label(k, every, mean)} | "
                       + " | ".join(_interval_cell(groups[n].get(k), task, values, mean) for n in curves) + " |")
        last = []
        for _, records in curves.values():
            steps = record_steps(records[-1], counted)
            last.append(_curve_cell(records[-1], task, values) + ("" if steps is None else f" at {steps:,}"))
        out.append("| last | " + " | ".join(last) + " |")
        out.append("")
    return "\n".join(out)
