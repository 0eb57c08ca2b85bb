"""Role profiles as text: a markdown table per recording (the CLI, Rerun's text document), CSV
rows, and the matching report."""

from __future__ import annotations

import csv
import math

import numpy as np

from .matching import RoleMatch
from .profile import RecordingRoles, RoleProfile

ACTION_SHORT = {
    "no_op": "no-op",
    "stop": "stop",
    "move_north": "N",
    "move_south": "S",
    "move_east": "E",
    "move_west": "W",
    "attack": "attack",
    "heal": "heal",
}
SPACE_WORD = {"role": "z", "embedding": "e", "labels": "given labels"}
CSV_FIELDS = (
    "recording",
    "window",
    "steps",
    "cluster_on",
    "task",
    "checkpoint",
    "cluster",
    "name",
    "share",
    "n_agent_steps",
    "unit_types",
    "actions",
    "focus_fire",
    "targets",
    "heal_targets",
    "hp",
    "dist_enemy",
    "dist_centroid",
    "front_share",
    "retreat",
    "q_chosen",
    "q_margin",
    "dwell_steps",
)


def _f(v, digits: int = 2) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def _mix(d: dict, short: dict | None = None, top: int = 3, floor: float = 0.005) -> str:
    items = [(k, v) for k, v in sorted(d.items(), key=lambda kv: -kv[1]) if v >= floor][:top]
    return ", ".join(f"{(short or {}).get(k, k)} {v:.2f}" for k, v in items) or "—"


def actions_text(p: RoleProfile) -> str:
    """Action mix with the four moves summed: 'attack 0.70, move 0.20 (W 0.15), stop 0.10'."""
    a = dict(p.actions)
    moves = {k: a.pop(k) for k in ("move_north", "move_south", "move_east", "move_west")}
    total = sum(moves.values())
    parts = []
    for k, v in sorted(list(a.items()) + [("move", total)], key=lambda kv: -kv[1]):
        if v < 0.005:
            continue
        if k == "move":
            best = max(moves, key=moves.get)
            parts.append(f"move {v:.2f} ({ACTION_SHORT[best]} {moves[best]:.2f})")
        else:
            parts.append(f"{ACTION_SHORT[k]} {v:.2f}")
    return ", ".join(parts) or "—"


def caption(rr: RecordingRoles) -> str:
    a, b = rr.window
    k = rr.k
    space = SPACE_WORD.get(rr.cluster_on, rr.cluster_on)
    return (
        f"**{rr.recording}** · {rr.task} ({rr.task_kind}) · window {rr.window_name} "
        f"(steps {a}–{max(a, b - 1)} of {rr.n_steps}) · k-means k={k} per step on {space}"
    )


def role_table_markdown(rr: RecordingRoles, transitions: bool = True) -> str:
    """A readable markdown table of one recording's roles (and its transition matrix)."""
    lines = [
        caption(rr),
        "",
        "| role | name | share | unit types | actions | focus fire | targets | hp | d enemy | d centroid "
        "| front | retreat | Q | Q margin | dwell |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in rr.clusters:
        targets = _mix(p.targets) + (f"; heals {_mix(p.heal_targets)}" if p.heal_targets else "")
        lines.append(
            f"| {p.cluster} | {p.name} | {p.share:.2f} | {_mix(p.unit_types)} | {actions_text(p)} "
            f"| {_f(p.focus_fire)} | {targets} | {_f(p.hp)} | {_f(p.dist_enemy, 1)} | {_f(p.dist_centroid, 1)} "
            f"| {_f(p.front_share)} | {_f(p.retreat)} | {_f(p.q_chosen)} | {_f(p.q_margin)} "
            f"| {_f(p.dwell_steps, 1)} |"
        )
    if transitions and rr.k > 0:
        lines += [
            "",
            "Transitions (row: role at t, column: role at t+1, share of the row's agent-steps):",
            "",
            "| from \\ to | " + " | ".join(str(c) for c in range(rr.k)) + " | steps |",
            "|---|" + "---|" * (rr.k + 1),
        ]
        for c in range(rr.k):
            lines.append(
                f"| {c} | "
                + " | ".join(f"{v:.2f}" for v in rr.transitions[c])
                + f" | {int(rr.transition_counts[c].sum())} |"
            )
    return "\n".join(lines) + "\n"


def match_markdown(m: RoleMatch) -> str:
    lines = (
        ["Matching (Hungarian) to " + m.recordings[0] + ":"]
        + [f"- {w}" for w in m.why.splitlines()]
        + [
            "",
            "| role | recording A | cluster A | recording B | cluster B | distance | largest profile differences (A vs B) |",
            "|---|---|---|---|---|---|---|",
        ]
    )
    for p in m.pairs:
        diffs = "; ".join(f"{f.replace('actions.', '')} {_f(a)} vs {_f(b)}" for f, a, b in p.differences)
        lines.append(
            f"| {p.role} | {p.recordings[0]} | {p.clusters[0]} {p.names[0]} | {p.recordings[1]} "
            f"| {p.clusters[1]} {p.names[1]} | {p.distance:.3f} ({p.method}) | {diffs} |"
        )
    for _j, (rid, mp) in enumerate(zip(m.recordings, m.maps)):
        lines.append(f"\n{rid}: " + ", ".join(f"cluster {c} -> role {g}" for c, g in mp.items()))
    return "\n".join(lines) + "\n"


def _cell(v):
    if isinstance(v, dict):
        return "; ".join(f"{k} {x:.4f}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return "-".join(str(x) for x in v)
    if v is None:
        return ""
    return v


def write_csv(rows: list[dict], path) -> None:
    """One row per (recording, window, cluster); dict columns as 'key share; key share'."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_FIELDS) + ["global_role"], extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r.get(k)) for k in list(CSV_FIELDS) + ["global_role"]})


def transitions_text(rr: RecordingRoles) -> str:
    return "\n".join(" ".join(f"{v:.2f}" for v in row) for row in np.asarray(rr.transitions))
