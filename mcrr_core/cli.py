"""The `mcrr` command line. Each sub-command imports what it needs when it runs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .learn.device import add_device_argument, device_of


def _int_list(text: str, minimum: int = 1) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < minimum:
        raise argparse.ArgumentTypeError(f"expected integers >= {minimum}, got {text!r}")
    return values


def use_threads(n: int | None = None) -> None:
    """Inference commands run small batches: one torch thread is fastest, and on a busy machine
    two threads spin against each other (MCRR_THREADS overrides)."""
    import os

    import torch

    torch.set_num_threads(n or int(os.environ.get("MCRR_THREADS", "1")))


def _seed_list(text: str) -> list[int]:
    return _int_list(text, minimum=0)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _json_line(obj) -> str:
    """Standard JSON (a value that could not be computed, NaN or inf, is null)."""
    import json

    from .serialization import finite_or_none

    return json.dumps(finite_or_none(obj), allow_nan=False)


def _writable_file(path) -> None:
    """Fail before any work when the file ``path`` cannot be written (its folder a file, or not writable)."""
    if path:
        from .learn.run_folder import check_writable_folder

        check_writable_folder(Path(path).parent)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number from 0 to 1, got {text!r}")
    return value


def cmd_maps(args) -> int:
    from .env.maps import SERIES_ORDER, all_maps, maps_of_series

    maps = maps_of_series(args.series) if args.series else list(all_maps().values())
    rank = {s: k for k, s in enumerate(SERIES_ORDER)}
    maps.sort(key=lambda m: (rank.get(m.series, 99), m.series))
    rows = [
        {
            "series": m.series,
            "map": m.name,
            "allies": m.describe_side("allies"),
            "enemies": m.describe_side("enemies"),
            "difficulty": m.difficulty or "-",
            "limit": m.limit,
            "paper": m.paper_role or "-",
            "rules": m.describe_rules(),
        }
        for m in maps
    ]
    from .bench import print_rows

    print_rows(rows, args.json)
    return 0


def cmd_play(args) -> int:
    import json

    import numpy as np

    from .env.combat_env import CombatEnv
    from .env.maps import get_map
    from .env.scripted import play_scripted
    from .learn.config import RULE_FIELDS, EnvSection

    # each rule flag's dest is the MapSpec field it overrides; unset flags keep the map's value
    spec = EnvSection(**{f: getattr(args, f) for f in RULE_FIELDS if getattr(args, f) not in (None, "")}).apply(
        get_map(args.map)
    )
    if args.episodes < 1:
        raise SystemExit(f"--episodes: expected a positive number of episodes, got {args.episodes}")
    env = CombatEnv(
        spec,
        batch_size=args.episodes,
        seed=args.seed,
        auto_reset=False,
        mirrored_start=args.mirrored_start,
        agents_follow_ai=args.policy == "ai",
    )
    o = play_scripted(env, args.policy, np.random.default_rng(args.seed))
    rates = {
        "win_rate": float(o.won.mean()),
        "loss_rate": float(o.lost.mean()),
        "draw_rate": float((~o.won & ~o.lost).mean()),
        "return": float(o.episode_return.mean()),
        "enemy_health_removed": float(o.health_removed.mean()),
    }
    if args.json:
        print(
            json.dumps(
                {
                    "map": env.map.name,
                    "policy": args.policy,
                    "episodes": args.episodes,
                    "seed": args.seed,
                    "rules": spec.describe_rules(),
                    "mirrored_start": args.mirrored_start,
                    **rates,
                }
            )
        )
        return 0
    agents = "the built-in AI" if args.policy == "ai" else f"scripted {args.policy}"
    print(
        f"{env.map.name}: {env.map.describe_side('allies')} (agents, {agents}) vs "
        f"{env.map.describe_side('enemies')} (built-in AI '{spec.opponent}', deciding every "
        f"{spec.opponent_decides}), limit {env.limit} steps; rules: {spec.describe_rules()}"
    )
    if args.episodes == 1:
        outcome = "won" if o.won[0] else ("lost" if o.lost[0] else ("time-out" if o.truncated[0] else "draw"))
        print(
            f"{outcome} after {int(o.length[0])} steps; return {o.episode_return[0]:.2f} "
            f"(max 20); dead allies {int(o.dead_allies[0])}/{env.n_agents}, "
            f"dead enemies {int(o.dead_enemies[0])}/{env.n_enemies}"
        )
    else:
        print(
            f"{args.episodes} episodes: win rate {rates['win_rate']:.3f}, loss rate "
            f"{rates['loss_rate']:.3f}, draw rate {rates['draw_rate']:.3f}, mean return "
            f"{rates['return']:.2f} (max 20), mean dead allies {o.dead_allies.mean():.2f}/"
            f"{env.n_agents}, mean dead enemies {o.dead_enemies.mean():.2f}/{env.n_enemies}, "
            f"enemy health removed {rates['enemy_health_removed']:.3f}"
        )
    return 0


def cmd_bench_env(args) -> list[dict]:
    from .bench import bench_env

    return [bench_env(m, b, args.steps, args.seed) for m in (args.map or ["2s3z"]) for b in args.batch]


def cmd_bench_train(args) -> list[dict]:
    from .bench import bench_train, bench_train_config

    if args.config:
        if args.map or args.variant:
            raise SystemExit(
                "mcrr bench train --config: the config names the maps and the variant "
                "(change them with --set run.variant=...)"
            )
        return bench_train_config(
            args.config, args.iterations, args.seed, args.set or [], args.epsilon, device=device_of(args)
        )
    if args.set:
        raise SystemExit("mcrr bench train --set: only with --config")
    variants = args.variant or ["mcrr", "no_role", "mattar", "qmix"]
    return [
        bench_train(v, m, args.iterations, args.seed or 0, device=device_of(args))
        for m in (args.map or ["3m"])
        for v in variants
    ]


def add_bench_env_arguments(s) -> None:
    s.add_argument("--map", action="append", help="map name (repeatable); default 2s3z")
    s.add_argument("--batch", type=_int_list, default=[1, 64], help="comma-separated batch sizes")
    s.add_argument("--steps", type=_positive_int, default=20000, help="env steps (copies x calls) per measurement")
    s.add_argument("--seed", type=int, default=0)


def add_bench_train_arguments(s) -> None:
    s.add_argument(
        "--config",
        help="benchmark this training config (its tasks, task_repeats, ratio of "
        "updates to episodes and settings); --iterations counts rounds",
    )
    s.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="with --config: change a field")
    s.add_argument("--epsilon", type=_probability, default=0.5, help="with --config: exploration while timed")
    s.add_argument("--map", action="append", help="map name (repeatable); default 3m")
    s.add_argument(
        "--variant",
        type=lambda t: t.split(","),
        default=None,
        help="comma-separated variants (default mcrr,no_role,mattar,qmix)",
    )
    s.add_argument("--iterations", type=_positive_int, default=20, help="timed iterations")
    s.add_argument("--seed", type=int, default=None, help="default 0 (--config: the config's run.seed)")
    add_device_argument(s)


def run_benchmark(run):
    def cmd(args) -> int:
        from .bench import print_rows

        rows = run(args)
        print_rows(rows, args.json)
        return 0

    return cmd


def cmd_train(args) -> int:
    from .learn.run_folder import check_writable_folder
    from .learn.trainer import Trainer

    if args.resume:
        if args.restart:
            raise SystemExit("mcrr train: --resume continues a run, --restart starts it again: give one")
        if args.set or args.seed is not None:
            raise SystemExit(
                "mcrr train --resume: a run continues with its own config; "
                "--set and --seed only apply when a run starts"
            )
        out = args.out or _default_out(args.config)
        trainer = Trainer.resume(
            out, command=sys.argv, threads=args.threads, total_env_steps=args.total, device=device_of(args)
        )
    else:
        if args.total is not None:
            raise SystemExit("mcrr train --total: only with --resume; a new run takes --set run.total_env_steps=N")
        cfg = _train_config(args)
        if args.threads:
            cfg.run.threads = args.threads
        out = Path(args.out) if args.out else Path("runs") / cfg.run.name
        if (out / "resume" / "manifest.json").exists() and not args.restart:
            raise SystemExit(
                f"mcrr train: {out} already holds a run; use --resume to continue it, "
                f"--out to start a new one or --restart to start clean there"
            )
        check_writable_folder(out)
        trainer = Trainer(cfg, out, command=sys.argv, restart=args.restart, device=device_of(args))
    print(f"training {trainer.cfg.run.variant} on {', '.join(trainer.cfg.run.source_tasks)} -> {trainer.out}")
    trainer.train(until_env_steps=args.until)
    return 0


def cmd_sweep(args) -> int:
    if args.status:
        if args.sweep_file:
            raise SystemExit("mcrr sweep --status DIR: give the sweep's output folder, not a sweep file")
        from .sweep.status import status_table, sweep_status

        sys.stdout.write(status_table(sweep_status(args.status)))
        return 0
    if not args.sweep_file:
        raise SystemExit("mcrr sweep: give a sweep file (examples/sweeps/*.toml) or --status DIR")
    from .sweep.ray_runner import run_sweep
    from .sweep.sweep_file import load_sweep

    results = run_sweep(load_sweep(args.sweep_file), args.out, address=args.address, max_concurrent=args.max_concurrent)
    return 1 if any("error" in r for r in results) else 0


def _train_config(args):
    """The config file with --seed (also suffixing run.name with -s<seed>) and --set applied."""
    from .learn.config import load_config

    if args.config is None:
        raise SystemExit("mcrr train: give --config FILE (configs/*.toml)")
    overrides = list(args.set or [])
    if args.seed is not None:
        name = load_config(args.config).run.name
        overrides = [f"run.seed={args.seed}", f'run.name="{name}-s{args.seed}"'] + overrides
    return load_config(args.config, overrides)


def _default_out(config_path):
    if config_path is None:
        raise SystemExit("mcrr train --resume: give --out RUN_DIR (or the --config it was started with)")
    from .learn.config import load_config

    return Path("runs") / load_config(config_path).run.name


def cmd_evaluate(args) -> int:
    use_threads()
    from .learn.evaluation import above_bound_text, evaluate_checkpoint, value_above_bound
    from .learn.loading import load_trained

    loaded = load_trained(args.checkpoint, device_of(args))
    if args.env:
        from .learn.config import config_from_dict, merge_tables, parse_override

        raw = loaded.cfg.to_dict()
        for text in args.env:
            raw = merge_tables(raw, parse_override(f"env.{text}"))
        loaded.cfg = config_from_dict(raw)
    for task in args.task:
        result = evaluate_checkpoint(loaded, task, episodes=args.episodes, seeds=args.seeds, epsilon=args.epsilon)
        if args.json:
            print(_json_line(result), flush=True)
        else:
            rules = "" if result["rules"] == "-" else f"; {result['rules']}"
            print(
                f"{task} ({result['kind']}{rules}): win rate {result['win_rate']:.3f} +- {result['win_rate_std']:.3f} "
                f"over {result['episodes']} episodes x {len(result['seeds'])} seeds"
                + (f", epsilon-greedy with epsilon {args.epsilon:g}" if args.epsilon > 0 else "")
                + "; "
                f"return {result['return']:.2f}; length {result['length']:.1f} "
                f"({result['time_out_rate']:.2f} timed out); Q_tot of the first step "
                f"{result['q_tot_start']:.2f} against a discounted return of {result['discounted_return']:.2f}"
                + (
                    f" ({above_bound_text(result['return_bound'])}: the values have diverged)"
                    if value_above_bound(result)
                    else ""
                )
                + "; actions "
                + ", ".join(f"{k} {v:.2f}" for k, v in result["action_share"].items())
            )
    return 0


def cmd_transfer(args) -> int:
    use_threads()
    from .learn.loading import load_trained
    from .learn.transfer import transfer_tasks

    loaded = load_trained(args.checkpoint, device_of(args))
    tasks = list(args.task or [])
    if args.unseen:
        from .env.maps import maps_of_series

        tasks += [
            m.name for m in maps_of_series(loaded.series) if m.name not in loaded.source_tasks and m.name not in tasks
        ]
    if not tasks:
        raise SystemExit("mcrr transfer: name tasks with --task T... or use --unseen")
    fitted = transfer_tasks(loaded, tasks, seed=args.seed)
    for task, entry in fitted.items():
        ws = ", ".join(f"{k} {v:.3f}" for k, v in sorted(entry["weights"].items(), key=lambda kv: -kv[1]))
        fit = (
            "one source task: nothing to fit"
            if entry["fit_loss"] is None
            else f"forward-model loss {entry['fit_loss']:.4f}"
        )
        print(f"{task}: w = {ws}  ({fit})")
    print(f"stored in {loaded.path}")
    return 0


def cmd_replay(args) -> int:
    use_threads()
    from .learn.loading import load_trained
    from .plugins import collect
    from .replay.runner import default_out_dir, replay_checkpoint

    if args.out:
        from .learn.run_folder import check_writable_folder

        check_writable_folder(args.out)
    _writable_file(None if args.rrd in (None, "auto") else args.rrd)
    loaded = load_trained(args.checkpoint, device_of(args))
    sinks, closers = [], []
    if args.rrd or args.connect or args.spawn:
        factories = collect("REPLAY_SINKS")
        if "rerun" not in factories:
            raise SystemExit("mcrr replay: the Rerun stream needs viz_app (pip install -e .)")
        out_dir = Path(args.out) if args.out else default_out_dir(loaded, args.task, args.seed)
        if args.rrd == "auto":
            args.rrd = str(out_dir / "replay.rrd")
        sink, close = factories["rerun"](args)
        sinks.append(sink)
        closers.append(close)
    if args.projections:  # 2-D projections fitted now, into the cache files the dashboard reads
        factories = collect("REPLAY_SINKS")
        if "projections" not in factories:
            raise SystemExit("mcrr replay --projections: needs viz_app (pip install -e .)")
        args.out = args.out or str(default_out_dir(loaded, args.task, args.seed))
        sink, close = factories["projections"](args)
        sinks.append(sink)
        closers.append(close)
    try:
        replay_checkpoint(
            loaded,
            args.task,
            episodes=args.episodes,
            seed=args.seed,
            epsilon=args.epsilon,
            out_dir=args.out,
            sinks=sinks,
            cluster_on=args.cluster_on,
        )
    finally:
        for close in closers:
            close()
    if args.rrd:
        print(f"Rerun recording: {args.rrd}  (open with: rerun {args.rrd})")
    return 0


def cmd_report(args) -> int:
    use_threads()
    from .atomic_io import write_text_atomic
    from .report import build_tables, comparison_markdown, evaluate_runs, finetune_markdown, to_markdown, write_csv

    for path in (args.markdown, args.csv, args.cache):
        _writable_file(path)
    results = evaluate_runs(args.runs, episodes=args.episodes, seeds=args.seeds, cache_path=args.cache)
    tables = build_tables(results)
    md = "\n".join(
        [to_markdown(tables), comparison_markdown(results)] + [finetune_markdown(f) for f in args.finetune or []]
    )
    print(md)
    if args.markdown:
        write_text_atomic(args.markdown, md)
    if args.csv:
        write_csv(tables, args.csv)
    return 0


def cmd_curves(args) -> int:
    from .report import compare_curves_markdown, learning_curves_markdown, parse_same_task

    try:
        same_task = parse_same_task(args.same_task)
    except ValueError as err:
        raise SystemExit(f"mcrr curves {err}") from None
    if len(args.run) == 1:
        print(learning_curves_markdown(args.run[0], every=args.every, values=args.values, mean=args.mean), end="")
    else:
        print(
            compare_curves_markdown(
                args.run,
                every=args.every,
                own_steps=args.own_steps,
                values=args.values,
                mean=args.mean,
                same_task=same_task,
            ),
            end="",
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .env.maps import OPPONENT_CLOCKS, OPPONENTS  # data only: no simulator import

    p = argparse.ArgumentParser(prog="mcrr", description="MCRR role studio: train, transfer and look inside MCRR.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("maps", help="list tasks: units per side, difficulty, step limit, paper role")
    s.add_argument("--series", help="SZ, M or MMM (or a custom series)")
    s.add_argument("--json", action="store_true", help="one JSON object per line")
    s.set_defaults(func=cmd_maps)

    s = sub.add_parser("play", help="play episodes with scripted agents and print the outcome")
    s.add_argument("map", nargs="?", default="2s3z")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--policy",
        choices=["focus_fire", "closest", "hold", "random", "ai"],
        default="focus_fire",
        help="the agents' script; ai: the built-in AI plays them with its own rule and clock",
    )
    s.add_argument("--episodes", type=int, default=1, help="play this many at once; print win rate and means")
    s.add_argument(
        "--mirrored-start",
        action="store_true",
        help="the enemies start at the mirror image of the agents' positions (same units both sides)",
    )
    s.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object: win_rate, loss_rate, draw_rate, return, enemy_health_removed",
    )
    s.add_argument("--opponent", choices=OPPONENTS, help="override the map's built-in AI policy")
    s.add_argument(
        "--opponent-decides",
        choices=OPPONENT_CLOCKS,
        help="override the map's clock of the built-in AI (every game loop or every env step)",
    )
    switch = argparse.BooleanOptionalAction
    s.add_argument(
        "--idle-agents-attack",
        action=switch,
        help="idle agents fire at the closest enemy in range, as SC2's units auto-acquire",
    )
    s.add_argument(
        "--unit-separation",
        action=switch,
        help="overlapping ground units push apart, as SC2's units collide (maps: on)",
    )
    s.add_argument(
        "--cooldown-jitter",
        action=switch,
        help="each weapon cooldown varies by -1..+2 game loops, as in SC2 (maps: on)",
    )
    s.add_argument(
        "--random-unit-order",
        action=switch,
        help="units act in a random order every game loop, as in SC2 (maps: on); off: simultaneous resolution",
    )
    s.set_defaults(func=cmd_play)

    s = sub.add_parser("train", help="multi-task training from a TOML config (variant in the config)")
    s.add_argument("--config", help="configs/*.toml")
    s.add_argument("--out", help="run directory (default runs/<run.name>)")
    s.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    s.add_argument(
        "--restart",
        action="store_true",
        help="start a new run in --out even though it holds an earlier run's metrics or state (they are removed)",
    )
    s.add_argument(
        "--threads", type=_positive_int, help="torch threads (overrides run.threads; use 1 when runs share cores)"
    )
    s.add_argument(
        "--until",
        type=_positive_int,
        metavar="ENV_STEPS",
        help="pause once the run has this many env steps (saves resume/ and model/; "
        "continue later with --resume), e.g. to give runs equal budgets",
    )
    s.add_argument(
        "--total",
        type=_positive_int,
        metavar="ENV_STEPS",
        help="with --resume: raise the run's budget (run.total_env_steps) to this many env "
        "steps, to train a finished run further",
    )
    s.add_argument("--seed", type=int, help="training seed (sets run.seed and appends -s<seed> to run.name)")
    s.add_argument(
        "--set",
        action="append",
        metavar="SECTION.FIELD=VALUE",
        help="change one config field (TOML value), e.g. --set train.lr=1e-3; repeatable",
    )
    add_device_argument(s)
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("sweep", help="a grid of training runs (variants x seeds x --set fields) on Ray")
    s.add_argument("sweep_file", nargs="?", help="sweep file (examples/sweeps/*.toml)")
    s.add_argument("--out", default="runs", help="trials go to OUT/<sweep name>/<trial> (default runs)")
    s.add_argument("--address", help="join this Ray cluster (default: start a local Ray)")
    s.add_argument(
        "--max-concurrent",
        type=_positive_int,
        metavar="N",
        help="trials at once on the local Ray (default: this machine's cores)",
    )
    s.add_argument("--status", metavar="DIR", help="print each trial's env steps, last evaluation and state")
    s.set_defaults(func=cmd_sweep)

    s = sub.add_parser("evaluate", help="greedy win rate and return of a checkpoint on tasks")
    s.add_argument("checkpoint")
    s.add_argument("--task", action="append", required=True)
    s.add_argument("--episodes", type=_positive_int, default=32)
    s.add_argument("--seeds", type=_seed_list, default=[0], help="evaluation seeds, comma-separated")
    s.add_argument(
        "--epsilon",
        type=_probability,
        default=0.0,
        help="act epsilon-greedily, as training collects (default 0: greedy)",
    )
    s.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="play under this simulator rule instead of the checkpoint's own (repeatable; "
        "\"\" means each map's own value, where SC2's randomness and collisions are on), "
        "e.g. unit_separation=true for a run trained without collisions",
    )
    s.add_argument("--json", action="store_true")
    add_device_argument(s)
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("transfer", help="fit task representations of unseen tasks (explainer frozen)")
    s.add_argument("checkpoint")
    s.add_argument("--task", nargs="+", help="unseen tasks of the checkpoint's series")
    s.add_argument("--unseen", action="store_true", help="every task of the series that is not a source task")
    s.add_argument("--seed", type=int, default=0)
    add_device_argument(s)
    s.set_defaults(func=cmd_transfer)

    s = sub.add_parser("replay", help="replay a checkpoint on a task: traces (+ Rerun stream or .rrd)")
    s.add_argument("checkpoint")
    s.add_argument("--task", required=True)
    s.add_argument("--episodes", type=_positive_int, default=1)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--epsilon", type=_probability, default=0.0, help="exploration during the replay (0 = greedy)")
    g = s.add_argument_group("Rerun (any combination)")
    g.add_argument("--rrd", nargs="?", const="auto", help="write a Rerun .rrd (default: next to the traces)")
    g.add_argument(
        "--connect", help="stream to a running Rerun viewer or relay (rerun+http://HOST:9876/relay, or a port)"
    )
    g.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer and stream to it")
    s.add_argument("--out", help="trace folder (default recordings/<checkpoint>-<task>-s<seed>)")
    s.add_argument(
        "--cluster-on",
        choices=["role", "embedding"],
        help="vector the per-step k-means clusters: role (z, the vector the views project; the "
        "default) or embedding (e; the default without a role encoder)",
    )
    s.add_argument(
        "--projections",
        help="fit these 2-D projections of each episode now (comma list of pca, tsne, "
        "umap) and write the cache files the dashboard reads",
    )
    add_device_argument(s)
    s.set_defaults(func=cmd_replay)

    from .roles.command import add_roles_command

    add_roles_command(sub)

    s = sub.add_parser("curves", help="learning curves of runs: greedy win rate (mean return) per source task")
    s.add_argument(
        "run",
        nargs="+",
        help="run directories or checkpoints (reads their metrics.jsonl); "
        "several: one table per source task, runs side by side",
    )
    s.add_argument("--every", type=_positive_int, default=100_000, help="one row per this many env steps")
    s.add_argument(
        "--own-steps",
        action="store_true",
        help="several runs: count each task's own env steps (runs with other train.task_repeats)",
    )
    s.add_argument(
        "--values",
        action="store_true",
        help="cells show each evaluation's first-step Q_tot / discounted return ('!': above the "
        "return bound, values diverging) instead of win rate (mean return)",
    )
    s.add_argument(
        "--mean",
        action="store_true",
        help="each cell is the mean of all evaluations in its interval of --every steps, with "
        "their count in [], instead of the interval's first evaluation",
    )
    s.add_argument(
        "--same-task",
        action="append",
        default=[],
        metavar="VARIANT=TASK",
        help="several runs: read a variant map as TASK, so that it shares TASK's table (e.g. "
        "examples/maps/unit_separation.toml:5m_vs_6m_sep=5m_vs_6m; repeatable)",
    )
    s.set_defaults(func=cmd_curves)

    s = sub.add_parser("report", help="win-rate table in the paper's layout, beside the paper's numbers")
    s.add_argument("runs", nargs="+", help="checkpoints or run directories")
    s.add_argument("--episodes", type=_positive_int, default=32)
    s.add_argument("--seeds", type=_seed_list, default=[0, 1, 2], help="evaluation seeds")
    s.add_argument("--cache", default="reports/eval-cache.json", help="stored evaluations (JSON)")
    s.add_argument(
        "--finetune",
        action="append",
        metavar="CURVES_JSON",
        help="add the fine-tuning curves written by `mcrr finetune` (repeatable)",
    )
    s.add_argument("--markdown", help="also write the Markdown table here")
    s.add_argument("--csv", help="also write the table as CSV")
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("bench", help="throughput benchmarks (a table, or JSON lines with --json)")
    bench = s.add_subparsers(dest="what", required=True)
    from .plugins import collect

    benchmarks = {
        "env": (add_bench_env_arguments, cmd_bench_env),
        "train": (add_bench_train_arguments, cmd_bench_train),
        **collect("BENCHMARKS"),
    }
    for name, (add_arguments, run) in benchmarks.items():
        b = bench.add_parser(name)
        add_arguments(b)
        b.add_argument("--json", action="store_true", help="one JSON object per line")
        b.set_defaults(func=run_benchmark(run))
    add_plugin_commands(sub)
    return p


def add_plugin_commands(sub) -> None:
    from .plugins import collect

    for name, (help_text, add_arguments, run) in collect("COMMANDS").items():
        s = sub.add_parser(name, help=help_text)
        add_arguments(s)
        s.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .env.maps import MapError

    try:
        return args.func(args)
    except (MapError, ValueError, OSError) as e:  # CheckpointError is a ValueError
        print(f"mcrr: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
