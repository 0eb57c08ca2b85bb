"""Selected agent-steps: what box / lasso picked in a projection, listed and exported as CSV.

A selection is `{"points": [[recording id, step, agent], ...]}` (the page's "selection" store).
The CSV has one row per agent-step: the recording, step and unit, the 2-D coordinates in the
projection shown, the role cluster and its name (the role profiles' name, as in every view),
the agent's state at that step (alive, hit points, action, target, Q of the chosen action), and
the per agent-step numbers the role profiles average (mcrr_core.roles.features, PROFILE_COLUMNS):

    action_kind             no_op, stop, move_north .. move_west, attack, heal
    hp_frac                 (health + shield) / (max health + max shield)
    dist_nearest_enemy      distance to the nearest living enemy (empty when none lives)
    dist_team_centroid      distance to the centroid of the living allies
    front_line              1 closer to the enemy centroid than the team's median ally, 0 not
    focus_fire              attacks only: 1 on one of the team's most-attacked targets, else 0
    retreat                 moves only: 1 away from the nearest living enemy, else 0
    q_margin                Q of the chosen action minus the mean Q of the legal actions

(empty where the number is undefined: no enemy alive, not an attack, not a move). With nothing
selected, the export holds every agent-step of the focus recording.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mcrr_core.replay.trace import TraceError, load_trace
from mcrr_core.roles.features import ACTION_KINDS, ATTACK, step_features

from .data import UnsafePath, load_view, resolve_id
from .role_labels import role_name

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
PROFILE_COLUMNS = [
    "action_kind",
    "hp_frac",
    "dist_nearest_enemy",
    "dist_team_centroid",
    "front_line",
    "focus_fire",
    "retreat",
    "q_margin",
]
CSV_COLUMNS += PROFILE_COLUMNS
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
            where = f"{v.task} s{v.header.get('seed')} ep{v.header.get('episode')} · " if len(rids) > 1 else ""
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


def _num(x, digits: int = 6) -> str:
    """A CSV number: "" for NaN / infinity (undefined), integers without a decimal point."""
    x = float(x)
    return "" if not np.isfinite(x) else f"{x:.{digits}g}"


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
                tr = load_trace(path)
                traces[rid] = (load_view(path), tr.arrays, step_features(tr.header, tr.arrays))
            except (TraceError, UnsafePath):
                traces[rid] = None
        got = traces[rid]
        if got is None:
            continue
        v, arr, f = got
        if not (0 <= t < v.T and 0 <= i < v.N):
            continue
        coords = p.for_id(rid) if p is not None else None
        x = y = ""
        if coords is not None and t < coords.shape[0]:
            x, y = f"{float(coords[t, i, 0]):.6g}", f"{float(coords[t, i, 1]):.6g}"
        c = int(v.cluster[t, i])
        kind = int(f.kind[t, i])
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
                role_name(v.role_names, c),
                int(arr["cluster_episode"][t, i]),
                int(bool(v.agent_alive[t, i])),
                f"{float(v.hp[t, i]):.4g}",
                a,
                _action_name(a, v.N),
                v.unit_labels[tgt] if 0 <= tgt < len(v.unit_labels) else "",
                _num(arr["q_chosen"][t, i]),
                ACTION_KINDS[kind],
                _num(f.hp[t, i], 4),
                _num(f.dist_enemy[t, i], 4),
                _num(f.dist_centroid[t, i], 4),
                _num(f.front[t, i]),
                _num(f.focus[t, i]) if kind == ATTACK and f.target[t, i] >= 0 else "",
                _num(f.retreat[t, i]),
                _num(f.q_margin[t, i]),
            ]
        )
    stem = Path(focus or "selection").name.replace(".trace.safetensors", "")
    return buf.getvalue(), f"mcrr-selection-{stem}.csv"
