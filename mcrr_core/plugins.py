"""Extension points: packages add commands, benchmarks and replay sinks without mcrr_core
importing them (viz_app registers the dashboard and the Rerun stream this way).

A plugin is a module named by an entry point in the group "mcrr.plugins" (pyproject.toml);
it may define:
    COMMANDS:     {name: (help, add_arguments(parser), run(args) -> int)}
    BENCHMARKS:   {name: (add_arguments(parser), run(args) -> list[dict])}
    REPLAY_SINKS: {name: factory(args) -> (sink(trace), close())}
"""
from __future__ import annotations

from functools import lru_cache
from importlib import import_module
from importlib.metadata import entry_points


@lru_cache(maxsize=None)
def plugin_modules() -> tuple:
    mods = []
    for ep in entry_points(group="mcrr.plugins"):
        mods.append(import_module(ep.value))
    return tuple(mods)


def collect(attribute: str) -> dict:
    out: dict = {}
    for mod in plugin_modules():
        out.update(getattr(mod, attribute, {}))
    return out
