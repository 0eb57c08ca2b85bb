"""The `mcrr` command line. Each sub-command imports what it needs when it runs."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _int_list(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def cmd_maps(args) -> int:
    from .env.maps import SERIES_ORDER, all_maps, maps_of_series
    maps = maps_of_series(args.series) if args.series else list(all_maps().values())
    rank = {s: k for k, s in enumerate(SERIES_ORDER)}
    maps.sort(key=lambda m: (rank.get(m.series, 99), m.series))
    rows = [{"series": m.series, "map": m.name, "allies": m.describe_side("allies"),
             "enemies": m.describe_side("enemies"), "difficulty": m.difficulty or "-",
             "limit": m.limit, "paper": m.paper_role or "-"} for m in maps]
    from .bench import print_rows
    print_rows(rows, args.json)
    return 0


def cmd_play(args) -> int:
    import numpy as np
    from .env.combat_env import CombatEnv
    from .env.scripted import focus_fire, random_legal
    env = CombatEnv(args.map, batch_size=1, seed=args.seed)
    obs = env.reset()
    rng = np.random.default_rng(args.seed)
    print(f"{env.map.name}: {env.map.describe_side('allies')} (agents, scripted {args.policy}) vs "
          f"{env.map.describe_side('enemies')} (built-in AI '{env.map.opponent}'), limit {env.limit} steps")
    while True:
        actions = focus_fire(obs, env.slot_entity) if args.policy == "focus_fire" else random_legal(obs, rng)
        res = env.step(actions)
        obs = res.obs
        if res.done[0]:
            outcome = "won" if res.won[0] else ("time-out" if res.truncated[0] else "lost")
            print(f"{outcome} after {int(res.episode_length[0])} steps; return {res.episode_return[0]:.2f} "
                  f"(max 20); dead allies {int(res.dead_allies[0])}/{env.n_agents}, "
                  f"dead enemies {int(res.dead_enemies[0])}/{env.n_enemies}")
            return 0


def cmd_bench(args) -> int:
    from .bench import bench_env, print_rows
    if args.what == "env":
        rows = []
        for map_name in args.map:
            for batch in args.batch:
                rows.append(bench_env(map_name, batch, args.steps, args.seed))
                if args.json:
                    print_rows(rows[-1:], True)
        if not args.json:
            print_rows(rows, False)
        return 0
    if args.what == "train":
        from .bench import bench_train
        rows = []
        for map_name in (args.map or ["3m"]):
            for variant in args.variant:
                rows.append(bench_train(variant, map_name, args.iterations, args.seed))
                if args.json:
                    print_rows(rows[-1:], True)
        if not args.json:
            print_rows(rows, False)
        return 0
    raise SystemExit(f"mcrr bench: unknown benchmark {args.what!r}")


def cmd_train(args) -> int:
    from .learn.config import load_config
    from .learn.trainer import Trainer
    if args.resume:
        out = args.out or _default_out(args.config)
        trainer = Trainer.resume(out, command=sys.argv)
    else:
        cfg = load_config(args.config)
        out = Path(args.out) if args.out else Path("runs") / cfg.run.name
        if (out / "resume" / "manifest.json").exists():
            raise SystemExit(f"mcrr train: {out} already holds a run; use --resume to continue it "
                             f"or --out to start a new one")
        trainer = Trainer(cfg, out, command=sys.argv)
    print(f"training {trainer.cfg.run.variant} on {', '.join(trainer.cfg.run.source_tasks)} -> {trainer.out}")
    trainer.train()
    return 0


def _default_out(config_path):
    if config_path is None:
        raise SystemExit("mcrr train --resume: give --out RUN_DIR (or the --config it was started with)")
    from .learn.config import load_config
    return Path("runs") / load_config(config_path).run.name


def cmd_evaluate(args) -> int:
    import json
    from .learn.evaluation import evaluate_checkpoint
    from .learn.loading import load_trained
    loaded = load_trained(args.checkpoint)
    for task in args.task:
        result = evaluate_checkpoint(loaded, task, episodes=args.episodes, seeds=args.seeds)
        if args.json:
            print(json.dumps(result), flush=True)
        else:
            print(f"{task} ({result['kind']}): win rate {result['win_rate']:.3f} +- {result['win_rate_std']:.3f} "
                  f"over {result['episodes']} episodes x {len(result['seeds'])} seeds; "
                  f"return {result['return']:.2f}; length {result['length']:.1f}")
    return 0


def cmd_transfer(args) -> int:
    from .learn.evaluation import transfer_tasks
    from .learn.loading import load_trained
    loaded = load_trained(args.checkpoint)
    fitted = transfer_tasks(loaded, args.task, seed=args.seed)
    for task, entry in fitted.items():
        ws = ", ".join(f"{k} {v:.3f}" for k, v in sorted(entry["weights"].items(), key=lambda kv: -kv[1]))
        print(f"{task}: w = {ws}  (forward-model loss {entry['fit_loss']:.4f})")
    print(f"stored in {loaded.path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mcrr", description="MCRR role studio: train, transfer and look inside MCRR.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("maps", help="list tasks: units per side, difficulty, step limit, paper role")
    s.add_argument("--series", help="SZ, M or MMM (or a custom series)")
    s.add_argument("--json", action="store_true", help="one JSON object per line")
    s.set_defaults(func=cmd_maps)

    s = sub.add_parser("play", help="play one episode with scripted agents and print the outcome")
    s.add_argument("map", nargs="?", default="2s3z")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--policy", choices=["focus_fire", "random"], default="focus_fire")
    s.set_defaults(func=cmd_play)

    s = sub.add_parser("train", help="multi-task training from a TOML config (variant in the config)")
    s.add_argument("--config", help="configs/*.toml")
    s.add_argument("--out", help="run directory (default runs/<run.name>)")
    s.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("evaluate", help="greedy win rate and return of a checkpoint on tasks")
    s.add_argument("checkpoint")
    s.add_argument("--task", action="append", required=True)
    s.add_argument("--episodes", type=int, default=32)
    s.add_argument("--seeds", type=_int_list, default=[0], help="evaluation seeds, comma-separated")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("transfer", help="fit task representations of unseen tasks (explainer frozen)")
    s.add_argument("checkpoint")
    s.add_argument("--task", nargs="+", required=True)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=cmd_transfer)

    s = sub.add_parser("bench", help="throughput benchmarks")
    s.add_argument("what", choices=["env", "train"])
    s.add_argument("--map", action="append", help="map name (repeatable); default 2s3z")
    s.add_argument("--batch", type=_int_list, default=[1, 64], help="comma-separated batch sizes")
    s.add_argument("--steps", type=int, default=20000, help="env steps (copies x calls) per measurement")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--variant", type=lambda t: t.split(","), default=["mcrr", "no_role", "mattar", "qmix"],
                   help="train: comma-separated variants")
    s.add_argument("--iterations", type=int, default=20, help="train: timed iterations")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "map", None) is None and args.command == "bench":
        args.map = ["2s3z"] if args.what == "env" else ["3m"]
    from .env.maps import MapError
    try:
        return args.func(args)
    except (MapError, ValueError, OSError) as e:   # CheckpointError is a ValueError
        print(f"mcrr: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
