"""Attention: each agent's entity attention as labelled bars (allies and enemies in their team
colours, a mark while the agent is dead), per head as a tensor, and the mixer's attention
(agents x state tokens) on the episode's own value range with dead agents' rows blanked.

The mixer gives a dead agent no weight: `RoleMixer._mix` zeroes its hypernetwork weight w1_i
and leaves it out of the pooled mean (and the runner masks its Q before mixing), so the
attention row a dead agent's query still computes feeds nothing. Its row is blanked to 0, drawn
in the lowest colour like a masked token (Rerun's tensor view draws NaN in the highest colour).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from mcrr_core.replay.trace import Trace

from .. import palette
from .columns import markdown, md_table, steps, tensor_column
from .map_view import entity_units, short_name
from .paths import MIXER_ATTENTION, MIXER_TOKENS, agent_attention_path, agent_heads_path, agent_status_path

BAR_HALF_HEIGHT = 0.36  # bars are one unit apart


def entity_short_names(trace: Trace, i: int) -> list[str]:
    """Agent i's entities as `a1 marauder`, `e4 marine` (the unit's short name and type)."""
    units = entity_units(trace)[i]
    type_names = trace.header.get("unit_type_names") or []
    out = []
    for j, u in enumerate(units):
        if u < 0:
            out.append(trace.header["entity_names"][i][j])
            continue
        t = int(trace.unit_type[u])
        kind = type_names[t] if 0 <= t < len(type_names) else ""
        out.append(f"{short_name(trace, int(u))} {kind}".strip())
    return out


def entity_is_enemy(trace: Trace, i: int) -> np.ndarray:
    """[E] bool: entity j of agent i is an enemy unit."""
    return entity_units(trace)[i] >= trace.n_agents


def death_step(trace: Trace, i: int) -> int | None:
    """The first step at which agent i is dead (None if it lives through the episode)."""
    dead = np.flatnonzero(~trace.unit_alive[: trace.n_steps, i].astype(bool))
    return int(dead[0]) if len(dead) else None


def attention_bars(trace: Trace, i: int):
    """Agent i's attention (mean over heads) as horizontal bars, entity j at y = -j:
    (centers [K, 2], half_sizes [K, 2], colors [K, 4], labels [K], lengths [T]); one bar per
    entity at each step the agent is alive, none while it is dead."""
    T = trace.n_steps
    w = trace.entity_attention[:, i].mean(axis=1)  # [T, E]
    E = w.shape[1]
    alive = trace.unit_alive[:T, i].astype(bool)
    names = entity_short_names(trace, i)
    team = np.where(entity_is_enemy(trace, i)[:, None], palette.rgba(palette.ENEMY), palette.rgba(palette.ALLY)).T
    t_idx = np.repeat(np.flatnonzero(alive), E)
    j_idx = np.tile(np.arange(E), int(alive.sum()))
    wk = w[t_idx, j_idx]
    centers = np.stack([wk / 2, -j_idx.astype(np.float32)], axis=1).astype(np.float32)
    half = np.stack([wk / 2, np.full(len(wk), BAR_HALF_HEIGHT)], axis=1).astype(np.float32)
    colors = team.T[j_idx] if len(j_idx) else np.zeros((0, 4), np.uint8)
    labels = [f"{names[j]} {v:.2f}" for j, v in zip(j_idx, wk)]
    return centers, half, colors, labels, np.where(alive, E, 0)


def log_entity_attention(trace: Trace, rec: rr.RecordingStream) -> None:
    """attention/agent_<i>/entities (Boxes2D bars), attention/agent_<i>/status (a mark while
    dead) and attention/agent_<i>/heads (Tensor heads x entities, the agent's episode range, 0
    while dead)."""
    T = trace.n_steps
    att = trace.entity_attention  # [T, N, heads, E]
    for i in range(trace.n_agents):
        centers, half, colors, labels, lengths = attention_bars(trace, i)
        cols = rr.Boxes2D.columns(centers=centers, half_sizes=half, colors=colors, labels=labels)
        rec.send_columns(agent_attention_path(i), indexes=steps(T), columns=cols.partition(lengths))
        rec.log(agent_attention_path(i), rr.Boxes2D.from_fields(show_labels=True), static=True)
        dead_from = death_step(trace, i)
        dead = ~trace.unit_alive[:T, i].astype(bool)
        E = att.shape[-1]
        top = float(att[:, i].mean(axis=1).max()) if T else 0.0
        n_dead = int(dead.sum())
        cols = rr.Points2D.columns(
            positions=np.tile([[max(top, 0.05) / 2, -(E - 1) / 2]], (n_dead, 1)).astype(np.float32),
            radii=np.full(n_dead, -8.0, np.float32),  # negative radius: UI points (an 8 px disc)
            colors=np.tile(palette.rgba(palette.ENEMY), (n_dead, 1)),
            labels=[f"{short_name(trace, i)} is dead (from step {dead_from})"] * n_dead,
        ).partition(dead.astype(np.int64))
        rec.send_columns(agent_status_path(i), indexes=steps(T), columns=cols)
        heads = np.where(dead[:, None, None], 0.0, att[:, i])
        rec.send_columns(
            agent_heads_path(i), indexes=steps(T), columns=[tensor_column(heads, dim_names=["head", "entity"])]
        )
        rec.log(agent_heads_path(i), rr.Tensor.from_fields(value_range=(0.0, max(top, 1e-6))), static=True)


def mixer_rows(trace: Trace) -> np.ndarray:
    """[T, N, X] the mixer attention with dead agents' rows blanked (0, the weight they get)."""
    T = trace.n_steps
    alive = trace.unit_alive[:T, : trace.n_agents].astype(bool)
    return np.where(alive[:, :, None], trace.mixer_attention, 0.0).astype(np.float32)


def mixer_value_range(trace: Trace) -> tuple[float, float]:
    """(min, max) of the living agents' mixer attention over the living tokens of the episode:
    the colour range of the mixer tensor (masked tokens are exactly 0 and would flatten it)."""
    T, N = trace.n_steps, trace.n_agents
    alive_rows = trace.unit_alive[:T, :N].astype(bool)
    tokens = np.concatenate([np.ones((T, 1), bool), trace.unit_alive[:T].astype(bool)], axis=1)  # [T, X]
    valid = alive_rows[:, :, None] & tokens[:, None, :]
    vals = trace.mixer_attention[valid]
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = float(vals.min()), float(vals.max())
    return (lo, hi) if hi > lo else (lo, lo + 1e-6)


def log_mixer_attention(trace: Trace, rec: rr.RecordingStream) -> None:
    """attention/mixer: tensor agents x tokens (token 0 = env, then every unit), dead agents'
    rows 0, on the episode's value range; attention/mixer_tokens: which column is which."""
    T = trace.n_steps
    rec.send_columns(
        MIXER_ATTENTION, indexes=steps(T), columns=[tensor_column(mixer_rows(trace), dim_names=["agent", "token"])]
    )
    rec.log(MIXER_ATTENTION, rr.Tensor.from_fields(value_range=mixer_value_range(trace)), static=True)
    tokens = trace.header["mixer_token_names"]
    lo, hi = mixer_value_range(trace)
    rec.log(
        MIXER_TOKENS,
        markdown(
            f"### Mixer attention tokens\n\nColour range {lo:.3f} to {hi:.3f} (this episode's living agents "
            f"over living tokens); a dead agent's row is blanked to 0 (drawn like a masked token): the mixer gives it no weight.\n\n"
            + md_table([(str(j), n) for j, n in enumerate(tokens)], head=("token", "name"))
        ),
        static=True,
    )
