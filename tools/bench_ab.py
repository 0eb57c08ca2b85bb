"""A/B training throughput of two source trees, interleaved: the training benchmark of
`mcrr bench train --config` runs in tree A, then B, then A, ... (same config, seed and
iterations), so both see the same load of a shared machine. Prints each run's env steps/s and
the median per tree, and their ratio.

    git worktree add --detach /tmp/base <commit>
    python tools/bench_ab.py /tmp/base . --config configs/M-collisions.toml --iterations 4 --repeats 3

Both trees run the same timing code: this repository's ``mcrr_core/bench.py``
(``bench_train_config``), loaded into the package ``mcrr_core`` of the tree under test (its
PYTHONPATH), so a tree from before `mcrr bench train --config` existed is measured too (the
module that held ``orthogonal_task_representations`` there, ``learn/task_transfer.py``, is
mapped to its later name). Extra arguments after `--` are config overrides for both trees
(e.g. `-- train.length_chunks=1`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HARNESS = Path(__file__).resolve().parents[1] / "mcrr_core" / "bench.py"


def run_in_tree(config: str, iterations: int, overrides: list[str]) -> None:
    """Run in the tree under test (cwd, PYTHONPATH): this repository's bench_train_config
    against that tree's package; prints one JSON line per row."""
    import importlib
    import importlib.util

    import mcrr_core.learn

    try:
        importlib.import_module("mcrr_core.learn.transfer")
    except ModuleNotFoundError:  # the tree's older layout
        sys.modules["mcrr_core.learn.transfer"] = importlib.import_module("mcrr_core.learn.task_transfer")
    spec = importlib.util.spec_from_file_location("mcrr_core._ab_bench", HARNESS)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    for row in bench.bench_train_config(config, iterations, overrides=overrides):
        print(json.dumps(row), flush=True)
    print(f"# {mcrr_core.learn.__file__}", file=sys.stderr)


def run_bench(tree: Path, args, extra: list[str]) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--run-in-tree", args.config, str(args.iterations), *extra]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"bench in {tree} failed:\n{out.stderr[-2000:]}")
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("tree_a")
    p.add_argument("tree_b")
    p.add_argument("--config", required=True, help="config path, relative to each tree")
    p.add_argument("--iterations", type=int, default=4, help="timed rounds per benchmark run")
    p.add_argument("--repeats", type=int, default=2, help="A/B pairs")
    argv = sys.argv[1:]
    if argv[:1] == ["--run-in-tree"]:
        run_in_tree(argv[1], int(argv[2]), argv[3:])
        return 0
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    trees = {"A": Path(args.tree_a), "B": Path(args.tree_b)}
    rates: dict[str, list[float]] = {"A": [], "B": []}
    cpu_rates: dict[str, list[float]] = {"A": [], "B": []}
    for repeat in range(args.repeats):
        for name, tree in trees.items():
            rows = run_bench(tree, args, extra)
            total = next(r for r in rows if r["task"] == "all")
            rates[name].append(total["env_steps_per_s"])
            cpu_rates[name].append(total["env_steps_per_cpu_s"])
            per_task = ", ".join(f"{r['task']} {r['s_per_update']:.3f}" for r in rows if r["task"] != "all")
            print(
                f"{name} run {repeat + 1}: {total['env_steps_per_s']:.1f} env steps/s, "
                f"{total['env_steps_per_cpu_s']:.1f} per CPU s, s per update {total['s_per_update']:.3f} "
                f"({per_task})",
                flush=True,
            )
    for label, values in (("env steps/s", rates), ("env steps per CPU s", cpu_rates)):
        med = {name: statistics.median(v) for name, v in values.items()}
        print(
            f"median {label}: A {med['A']:.1f} ({trees['A']}), B {med['B']:.1f} ({trees['B']}); "
            f"B / A = {med['B'] / med['A']:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
