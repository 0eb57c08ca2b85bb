"""Extension points: packages add commands, benchmarks and replay sinks without mcrr_core
importing them (viz_app registers the dashboard and the Rerun stream this way).

A plugin is a module named by an entry point in the group "mcrr.plugins" (pyproject.toml);
it may define:
    COMMANDS:     {name: (help, add_arguments(parser), run(args) -> int)}
    BENCHMARKS:   {name: (add_arguments(parser), run(args) -> list[dict])}
    REPLAY_SINKS: {name: factory(args) -> (sink(trace), close())}
Keep a plugin module light: import heavy libraries inside the functions, not at the top.
"""

from __future__ import annotations

import sys
from functools import cache
from importlib import import_module
from importlib.metadata import entry_points


@cache
def plugin_modules() -> tuple:
    mods = []
    for ep in entry_points(group="mcrr.plugins"):
        try:
            mods.append(import_module(ep.value))
        except ImportError as e:  # a broken plugin must not take the whole command line down
            print(f"mcrr: warning: plugin {ep.name} ({ep.value}) not loaded: {e}", file=sys.stderr)
    return tuple(mods)


def collect(attribute: str) -> dict:
    out: dict = {}
    for mod in plugin_modules():
        out.update(getattr(mod, attribute, {}))
    return out
