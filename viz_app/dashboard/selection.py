"""Selected agent-steps: what box / lasso picked in a projection, listed and exported as CSV.

A selection is `{"points": [[recording id, step, agent], ...]}` (the page's "selection" store).
The CSV has one row per agent-step: the recording, step and unit, the 2-D coordinates in the
projection shown, the role cluster and its name, and the agent's profile at that step (alive,
hit points, action, target, Q of the chosen action). With nothing selected, the export holds
every agent-step of the focus recording.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mcrr_core.replay.trace import TraceError, load_trace

from .data import UnsafePath, load_view, resolve_id

CSV_COLUMNS = [
    "recording",
    "checkpoint",
    "task",
    "step",
    "agent",
    "unit",
    "unit_type",
    "projection",
    "x",
    "y",
    "cluster",
    "role_name",
    "cluster_episode",
    "alive",
    "hp",
    "action",
    "action_name",
    "target",
    "q_chosen",
]
LIST_MAX = 12  # agents listed by name in the page; the rest are counted
MOVES = ["no-op", "stop", "move north", "move south", "move east", "move west"]


def parse_selected_points(selection) -> list[tuple[str, int, int]]:
    """[(recording id, step, agent)] from the page's store; malformed entries are dropped."""
    out = []
    for p in (selection or {}).get("points", []) or []:
        try:
            rid, t, i = p
            out.append((str(rid), int(t), int(i)))
        except (TypeError, ValueError):
            continue
    return out


def _ranges(steps: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> "1–3, 7, 9–10"."""
    steps = sorted(set(steps))
    parts, start, prev = [], None, None
    for s in steps + [None]:
        if start is None:
            start = prev = s
        elif s is not None and s == prev + 1:
            prev = s
        else:
            parts.append(f"{start}" if start == prev else f"{start}–{prev}")
            start = prev = s
    return ", ".join(parts)


def describe_selection(root, selection) -> list | str:
    """The page's list of the selection: "12 agent-steps · ally 3 (marine): steps 10–14 · …"."""
    pts = parse_selected_points(selection)
    if not pts:
        return "box or lasso points (toolbar) to select agent-steps"
    by: dict[tuple[str, int], list[int]] = {}
    for rid, t, i in pts:
        by.setdefault((rid, i), []).append(t)
    rids = list(dict.fromkeys(rid for rid, _, _ in pts))
    items = []
    for (rid, i), steps in list(by.items())[:LIST_MAX]:
        try:
            v = load_view(resolve_id(root, rid))
            name = v.agent_label(i) if 0 <= i < v.N else f"agent {i}"
            where = f"{v.task} s{v.header.get('seed')} · " if len(rids) > 1 else ""
        except (TraceError, UnsafePath):
            name, where = f"agent {i}", ""
        items.append(f"{where}{name}: steps {_ranges(steps)}")
    more = f" · and {len(by) - LIST_MAX} more agents" if len(by) > LIST_MAX else ""
    n = len(pts)
    return [
        f"{n} agent-step{'s' if n != 1 else ''} selected"
        + (f" in {len(rids)} recordings" if len(rids) > 1 else "")
        + " · "
        + " · ".join(items)
        + more
    ]


def _action_name(a: int, n_agents: int) -> str:
    if 0 <= a < len(MOVES):
        return MOVES[a]
    return f"target slot {a - len(MOVES)}"


def selection_csv(service, root, selection, proj, focus) -> tuple[str | None, str]:
    """(CSV text, file name) of the selection, or of every agent-step of `focus` if none."""
    pts = parse_selected_points(selection)
    p = service.get((proj or {}).get("shown"))
    if not pts:
        if not focus:
            return None, ""
        try:
            v = load_view(resolve_id(root, focus))
        except (TraceError, UnsafePath):
            return None, ""
        pts = [(focus, t, i) for t in range(v.T) for i in range(v.N)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    traces: dict[str, tuple] = {}
    for rid, t, i in pts:
        if rid not in traces:
            try:
                path = resolve_id(root, rid)
                traces[rid] = (load_view(path), load_trace(path).arrays)
            except (TraceError, UnsafePath):
                traces[rid] = None
        got = traces[rid]
        if got is None:
            continue
        v, arr = got
        if not (0 <= t < v.T and 0 <= i < v.N):
            continue
        coords = p.for_id(rid) if p is not None else None
        x = y = ""
        if coords is not None and t < coords.shape[0]:
            x, y = f"{float(coords[t, i, 0]):.6g}", f"{float(coords[t, i, 1]):.6g}"
        c = int(v.cluster[t, i])
        names = v.header.get("role_names")
        role_name = (
            str(names[c]) if isinstance(names, list) and 0 <= c < len(names) else (f"role {c}" if c >= 0 else "dead")
        )
        a = int(arr["action"][t, i])
        tgt = int(v.target[t, i])
        w.writerow(
            [
                rid,
                v.checkpoint,
                v.task,
                t,
                i,
                v.agent_label(i),
                v.type_names[i],
                p.method if p is not None else "",
                x,
                y,
                c,
                role_name,
                int(arr["cluster_episode"][t, i]),
                int(bool(v.agent_alive[t, i])),
                f"{float(v.hp[t, i]):.4g}",
                a,
                _action_name(a, v.N),
                v.unit_labels[tgt] if 0 <= tgt < len(v.unit_labels) else "",
                "" if not np.isfinite(arr["q_chosen"][t, i]) else f"{float(arr['q_chosen'][t, i]):.6g}",
            ]
        )
    stem = Path(focus or "selection").name.replace(".trace.safetensors", "")
    return buf.getvalue(), f"mcrr-selection-{stem}.csv"
