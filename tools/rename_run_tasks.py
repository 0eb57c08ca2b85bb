#!/usr/bin/env python3
"""Rename a trained run's tasks where the new names play the same game (mcrr_core/learn/rename_tasks.py).

    .venv/bin/python tools/rename_run_tasks.py SRC DST --task OLD=NEW [--task ...] [--env FIELD=VALUE ...] [--name NAME]

SRC is a run directory (model/, best/, resume/ and metrics.jsonl) or one checkpoint directory.
Example: the M run trained on the collision variants of the M maps becomes a run of
configs/M-collisions.toml's tasks (docs/training-runs.md, "M with collisions"):

    P=examples/maps/unit_separation.toml
    .venv/bin/python tools/rename_run_tasks.py training-state/mcrr-M-sep-bal-s1 training-state/mcrr-M-collisions-s1 \\
        --env unit_separation=true --name mcrr-M-collisions-s1 \\
        $(for t in 5m 5m_vs_6m 8m_vs_9m 10m_vs_11m; do echo --task $P:${t}_sep=$t; done)
"""
import argparse
import sys
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcrr_core.learn.rename_tasks import rename_run_tasks  # noqa: E402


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
    except ValueError as e:                       # CheckpointError and config errors: one line each
        print(f"rename_run_tasks: {e}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
