"""The `mcrr` command line. Each sub-command imports what it needs when it runs."""
from __future__ import annotations

import argparse
import sys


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
    raise SystemExit(f"mcrr bench: unknown benchmark {args.what!r}")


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

    s = sub.add_parser("bench", help="throughput benchmarks")
    s.add_argument("what", choices=["env"])
    s.add_argument("--map", action="append", help="map name (repeatable); default 2s3z")
    s.add_argument("--batch", type=_int_list, default=[1, 64], help="comma-separated batch sizes")
    s.add_argument("--steps", type=int, default=20000, help="env steps (copies x calls) per measurement")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "map", None) is None and args.command == "bench":
        args.map = ["2s3z"]
    from .env.maps import MapError
    try:
        return args.func(args)
    except MapError as e:
        print(f"mcrr: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
