#!/usr/bin/env python3
"""Give a trained run's tasks other names, when the new names play the same game.

A run trained on a map file's variant tasks (`examples/maps/unit_separation.toml:5m_vs_6m_sep`:
5m_vs_6m with collisions) is, step for step, the run of the paper's task under run rules that
give it the same game (`[env] unit_separation = true` on `5m_vs_6m`): the simulator never reads a
map's name. Renaming its tasks lets the run's checkpoint be used as such a run (its unseen tasks
are then played under the same rules, and tables put it beside runs on the paper's names).

Every checkpoint of the run (model/, best/, resume/, or one checkpoint directory) and its metric
log are rewritten into a new directory: each task name, as a key or a value anywhere in them, is
replaced; the config gets the new rules; the provenance records the renaming. Weights, optimiser
state and every number are copied unchanged. Refused, before anything is written, when a renamed
task would not play exactly the old task's game under the new rules, when a name is not one of
the run's source tasks, or when the target exists.

    .venv/bin/python tools/rename_run_tasks.py SRC DST --task OLD=NEW [--task ...] [--env FIELD=VALUE ...] [--name NAME]

SRC is a run directory (model/, best/, resume/ and metrics.jsonl) or one checkpoint directory.
Example: the M run trained on the collision variants of the M maps becomes a run of
configs/M-collisions.toml's tasks (docs/research/training-runs.md, "M with collisions"):

    P=examples/maps/unit_separation.toml
    .venv/bin/python tools/rename_run_tasks.py runs/mcrr-M-sep-bal-s1 runs/mcrr-M-collisions-s1 \\
        --env unit_separation=true --name mcrr-M-collisions-s1 \\
        $(for t in 5m 5m_vs_6m 8m_vs_9m 10m_vs_11m; do echo --task $P:${t}_sep=$t; done)
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tomllib
from dataclasses import fields
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcrr_core import atomic_io  # noqa: E402
from mcrr_core import checkpoint as ckpt  # noqa: E402
from mcrr_core.learn.config import RULE_FIELDS, read_checkpoint_config  # noqa: E402

CHECKPOINT_PARTS = ("model", "best", "resume")  # the checkpoints a run directory holds


def rename_values(obj: Any, names: dict[str, str]) -> Any:
    """obj with every dict key and string equal to a key of `names` replaced by its value
    (strings only where whole; tuples stay tuples; tensors, arrays and numbers untouched)."""
    if isinstance(obj, str):
        return names.get(obj, obj)
    if isinstance(obj, dict):
        return {rename_values(k, names): rename_values(v, names) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(rename_values(v, names) for v in obj)
    return obj


def _checkpoint_dirs(src: Path, dst: Path) -> list[tuple[Path, Path]]:
    if (src / ckpt.MANIFEST).exists():
        return [(src, dst)]
    pairs = [(src / part, dst / part) for part in CHECKPOINT_PARTS if (src / part / ckpt.MANIFEST).exists()]
    if not pairs:
        raise ckpt.CheckpointError(
            f"{src}: expected a checkpoint or a run directory holding {', '.join(CHECKPOINT_PARTS)}/"
        )
    return pairs


def renamed_run_config(config: dict, names: dict[str, str], env: dict, run_name: str) -> dict:
    """The checkpoint's config.json with the tasks renamed, the run rules set and the run named."""
    out = rename_values(copy.deepcopy(config), names)
    train_config = out["train_config"]
    unknown = sorted(set(env) - set(RULE_FIELDS))
    if unknown:
        raise ValueError(f"env.{unknown[0]}: unknown rule; expected one of {', '.join(RULE_FIELDS)}")
    train_config["env"] = {**train_config.get("env", {}), **env}
    if run_name:
        train_config["run"]["name"] = run_name
    return out


def check_same_games(old_train_config: dict, new_train_config: dict, names: dict[str, str], where: Path) -> None:
    """Each renamed task, under the new rules, must play its old task's game under the old rules."""
    old_cfg, new_cfg = read_checkpoint_config(old_train_config), read_checkpoint_config(new_train_config)
    tasks = new_cfg.run.source_tasks
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"{where}: the renamed source tasks {', '.join(tasks)} name one task twice")
    for old, new in names.items():
        if old not in old_cfg.run.source_tasks:
            raise ValueError(f"{where}: {old!r} is not one of its source tasks ({', '.join(old_cfg.run.source_tasks)})")
        was, now = old_cfg.task_map(old).game(), new_cfg.task_map(new).game()
        if was != now:
            differ = [f.name for f in fields(was) if f.compare and getattr(was, f.name) != getattr(now, f.name)]
            raise ValueError(
                f"{old} -> {new}: not the same game under the new rules (differs in "
                f"{', '.join(differ)}); set them with --env FIELD=VALUE"
            )


def renamed_jsonl(records: list, names: dict[str, str]) -> str:
    """A metric log, one JSON record a line, with the tasks renamed."""
    return "".join(json.dumps(rename_values(r, names), sort_keys=True) + "\n" for r in records)


def rename_run_tasks(
    src: str | Path, dst: str | Path, names: dict[str, str], env: dict | None = None, run_name: str = ""
) -> list[Path]:
    """Write the renamed copy of run or checkpoint `src` to `dst`; returns the checkpoints written."""
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise ValueError(f"{dst}: exists; give a new directory")
    if not names:
        raise ValueError("expected at least one task to rename (OLD=NEW)")
    pairs = _checkpoint_dirs(src, dst)
    src_is_run = pairs[0][0] != src  # a run directory, not one checkpoint
    loaded = [(ckpt.load_checkpoint(a), b) for a, b in pairs]  # all read before anything is written
    env = dict(env or {})
    for c, _ in loaded:
        if c.config.get("format") != "mcrr-run-config" or "train_config" not in c.config:
            raise ckpt.CheckpointError(
                f"{c.path / ckpt.CONFIG}: format: expected 'mcrr-run-config' with a train_config"
            )
    new_configs = [renamed_run_config(c.config, names, env, run_name) for c, _ in loaded]
    for (c, _), new in zip(loaded, new_configs):
        check_same_games(c.config["train_config"], new["train_config"], names, c.path)
    record = {
        "from": str(src),
        "tasks": dict(names),
        "env": env,
        "by": "tools/rename_run_tasks.py",
        "checked": "each renamed task under the new rules plays its old task's game under the old rules",
    }
    dst.mkdir(parents=True)
    written = []
    run_log = src / "metrics.jsonl"
    if src_is_run and run_log.exists():
        atomic_io.write_text_atomic(dst / "metrics.jsonl", renamed_jsonl(atomic_io.read_jsonl(run_log), names))
    for (c, target), config in zip(loaded, new_configs):
        metrics = renamed_jsonl(c.metrics, names).encode() if c.metrics is not None else None
        provenance = dict(rename_values(c.provenance, names), renamed=record)
        written.append(
            ckpt.save_checkpoint(
                target,
                config=config,
                weights=c.weights,
                task_reps=rename_values(c.task_reps, names),
                train_state=rename_values(c.train_state, names),
                optimizer_state=c.optimizer_state,
                provenance=provenance,
                extra_tensors=c.extra_tensors or None,
                metrics_jsonl=metrics,
            )
        )
    return written


def pair(text: str) -> tuple[str, str]:
    old, sep, new = text.rpartition("=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"{text!r}: expected OLD=NEW")
    return old, new


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--task", type=pair, action="append", required=True, help="OLD=NEW (repeatable)")
    p.add_argument("--env", type=pair, action="append", default=[], help="run rule FIELD=VALUE (TOML value)")
    p.add_argument("--name", default="", help="the run's new run.name")
    args = p.parse_args(argv)
    env = {}
    for field, value in args.env:
        try:
            env[field] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            env[field] = value
    try:
        written = rename_run_tasks(args.src, args.dst, dict(args.task), env, args.name)
    except ValueError as e:  # CheckpointError and config errors: one line each
        print(f"rename_run_tasks: {e}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
