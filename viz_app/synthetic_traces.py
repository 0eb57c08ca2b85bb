"""Realistic synthetic replay traces for the dashboard's tests and benchmark.

`make_trace()` builds a `Trace` that passes `mcrr_core.replay.trace.validate()`: an MMM-like
battle (10 agents: 2 marauders, 7 marines, 1 medivac vs the same), 150 steps, 3 role clusters
that migrate over the episode, units that advance and fight, deaths, attack/heal targets,
entity and mixer attention rows that sum to 1, and cluster labels that are -1 for dead agents.
`write_recording()` saves one under `<root>/<checkpoint>-<task>-s<seed>/episode_000.trace.safetensors`
(the replay runner's layout).
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from mcrr_core.env.layout import UNIT_TYPES
from mcrr_core.replay.trace import TRACE_FORMAT, TRACE_SUFFIX, TRACE_VERSION, Trace, save_trace

MMM_ALLIES = ("marauder", "marauder") + ("marine",) * 7 + ("medivac",)
MMM_ENEMIES = MMM_ALLIES
HP = {"marine": 45.0, "marauder": 125.0, "medivac": 150.0, "stalker": 80.0, "zealot": 100.0}
SHIELD = {"stalker": 80.0, "zealot": 50.0}


def _softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    return (e / e.sum(axis=axis, keepdims=True)).astype(np.float32)


def unit_label(team: int, k: int, kind: str) -> str:
    """As the replay runner names units: "ally 3 (marine)", "enemy 0 (medivac)"."""
    return f"{'ally' if team == 0 else 'enemy'} {k} ({kind})"


def make_trace(
    n_steps: int = 150,
    seed: int = 0,
    task: str = "MMM",
    checkpoint: str = "mcrr-mmm",
    task_kind: str = "source",
    status: str = "complete",
    allies=MMM_ALLIES,
    enemies=MMM_ENEMIES,
    role_dim: int = 16,
    embed_dim: int = 32,
    n_heads: int = 4,
    n_clusters: int = 3,
    episode: int = 0,
    series: str = "MMM",
    won: bool = True,
    deaths: bool = True,
) -> Trace:
    rng = np.random.default_rng(seed)
    T, N, M = int(n_steps), len(allies), len(enemies)
    U, E, X = N + M, N - 1 + M, 1 + N + M
    S = max(N, M)
    A = 6 + S
    names = list(allies) + list(enemies)
    team = np.array([0] * N + [1] * M, np.int32)
    utype = np.array([UNIT_TYPES.index(n) for n in names], np.int32)
    hp_max = np.array([HP[n] for n in names], np.float32)
    sh_max = np.array([SHIELD.get(n, 0.0) for n in names], np.float32)

    # --- deaths: a few allies, most or all enemies, at random steps in the second half
    death = np.full(U, T + 10)
    if deaths:
        for u in rng.choice(N, size=max(1, N // 3), replace=False):
            death[u] = int(rng.integers(T // 3, T))
        n_enemy_dead = M if won else M // 2
        for u in N + rng.choice(M, size=n_enemy_dead, replace=False):
            death[u] = int(rng.integers(T // 4, T))
    steps = np.arange(T + 1)[:, None]
    alive = (steps < death[None, :]).astype(np.uint8)

    # --- positions: two lines advancing to a front in the middle, then jittering fights
    start = np.zeros((U, 2), np.float32)
    for lo, n, x0, dx in ((0, N, 6.0, -1.8), (N, M, 26.0, 1.8)):
        k = np.arange(n)
        start[lo : lo + n, 0] = x0 + dx * (k % 2)
        start[lo : lo + n, 1] = 16 + 2.2 * (k // 2 - (n - 1) // 4)
    front = start.copy()
    front[:, 0] = np.where(team == 0, 13.0, 19.0) + (start[:, 0] - np.where(team == 0, 6.0, 26.0))
    advance = np.clip(steps / (0.3 * T), 0, 1)[:, :, None]
    walk = np.cumsum(rng.normal(0, 0.15, size=(T + 1, U, 2)), axis=0)
    pos = (start[None] * (1 - advance) + front[None] * advance + walk).astype(np.float32)
    for u in range(U):  # dead units stay where they fell
        if death[u] <= T:
            pos[death[u] :, u] = pos[death[u] - 1, u]

    # --- health falls towards zero at death
    frac = np.ones((T + 1, U), np.float32)
    for u in range(U):
        if death[u] <= T:
            t0 = max(1, int(0.3 * T))
            ramp = np.clip((steps[:, 0] - t0) / max(1, death[u] - t0), 0, 1)
            frac[:, u] = 1.0 - 0.9 * ramp
            frac[death[u] :, u] = 0.0
    hp = (frac * hp_max[None]).astype(np.float32)
    shield = (np.minimum(1.0, frac * 1.2) * sh_max[None]).astype(np.float32)
    shield[alive == 0] = 0.0

    # --- targets: after contact each live unit attacks a live enemy (medivacs heal an ally)
    target = np.full((T + 1, U), -1, np.int32)
    for t in range(int(0.25 * T), T):
        live_a = [u for u in range(N) if alive[t, u]]
        live_e = [u for u in range(N, U) if alive[t, u]]
        for u in range(U):
            if not alive[t, u]:
                continue
            if names[u] == "medivac":
                pool = [v for v in (live_a if u < N else live_e) if v != u]
            else:
                pool = live_e if u < N else live_a
            if pool and rng.random() < 0.85:
                target[t, u] = int(pool[(u + t // 7) % len(pool)])

    # --- roles: 3 clusters by unit kind early; some marines migrate late; the dead drift apart
    # one checkpoint = one role space: the cluster centres depend on the checkpoint, not the task
    ck = np.random.default_rng(zlib.crc32(checkpoint.encode()))
    base = ck.normal(0, 3.0, size=(n_clusters + 1, role_dim)).astype(np.float32)
    w_embed = ck.normal(0, 1 / np.sqrt(role_dim), size=(role_dim, embed_dim)).astype(np.float32)
    kind_cluster = {"marauder": 0, "marine": 1, "medivac": 2, "stalker": 0, "zealot": 1}
    member = np.zeros((T, N), np.int32)
    for i in range(N):
        member[:, i] = kind_cluster[names[i]] % n_clusters
    migrants = [i for i in range(N) if names[i] == "marine"][:3]
    for j, i in enumerate(migrants):
        member[int(T * (0.45 + 0.1 * j)) :, i] = 0  # marines taking on a frontline role
    drift = np.cumsum(rng.normal(0, 0.08, size=(T, n_clusters + 1, role_dim)), axis=0).astype(np.float32)
    role = np.zeros((T, N, role_dim), np.float32)
    for t in range(T):
        for i in range(N):
            c = member[t, i] if alive[t, i] else n_clusters  # dead agents share one region
            role[t, i] = base[c] + drift[t, c] + rng.normal(0, 0.8, role_dim)
    embedding = np.tanh(role @ w_embed + rng.normal(0, 0.1, size=(T, N, embed_dim))).astype(np.float32)
    cluster_step = np.where(alive[:T, :N] == 1, member, -1).astype(np.int32)
    cluster_episode = member.copy()
    quality = (0.55 + 0.25 * np.sin(np.arange(T) / 17.0) + rng.normal(0, 0.03, T)).astype(np.float32)
    quality[:2] = np.nan

    # --- entity attention: agents look at nearby live enemies; heads differ in temperature
    ent_unit = np.array([[k for k in range(N) if k != i] + list(range(N, U)) for i in range(N)])
    dist = np.linalg.norm(pos[:T, ent_unit] - pos[:T, :N][:, :, None], axis=-1)  # [T, N, E]
    ent_alive = alive[:T, ent_unit].astype(bool)
    is_enemy = ent_unit >= N
    temps = np.linspace(0.5, 2.0, n_heads)
    logits = (
        -dist[:, :, None, :] / (3.0 * temps[None, None, :, None])
        + 1.5 * is_enemy[None, :, None, :]
        + rng.normal(0, 0.3, size=(T, N, n_heads, E))
    )
    logits = np.where(ent_alive[:, :, None, :], logits, -30.0)
    ent_att = _softmax(logits)
    mix_logits = rng.normal(0, 0.6, size=(T, N, X))
    mix_logits[:, :, 1:] += np.where(alive[:T] == 1, 0.8, -4.0)[:, None, :]
    mix_att = _softmax(mix_logits)

    # --- actions and Q-values
    avail = (rng.random((T, N, A)) < 0.7).astype(np.uint8)
    avail[:, :, 1] = 1  # stop is always available
    avail[alive[:T, :N] == 0] = 0
    avail[alive[:T, :N] == 0, 0] = 1  # dead agents: only no-op
    q = rng.normal(0, 1, (T, N, A)).astype(np.float32)
    q[avail == 0] = np.nan
    action = np.nanargmax(np.where(avail == 1, q, -np.inf), axis=-1).astype(np.int32)
    q_chosen = np.take_along_axis(np.nan_to_num(q, nan=0.0), action[..., None], -1)[..., 0].astype(np.float32)
    reward = np.clip(rng.normal(0.1, 0.05, T), 0, None).astype(np.float32)
    q_tot = np.cumsum(rng.normal(0, 0.1, T)).astype(np.float32) + 5.0

    labels = [unit_label(int(team[u]), u if u < N else u - N, names[u]) for u in range(U)]
    header = {
        "format": TRACE_FORMAT,
        "version": TRACE_VERSION,
        "status": status,
        "checkpoint": checkpoint,
        "variant": "mcrr",
        "series": series,
        "task": task,
        "task_kind": task_kind,
        "seed": int(seed),
        "episode": int(episode),
        "n_agents": N,
        "n_enemies": M,
        "n_steps": T,
        "unit_names": labels,
        "unit_type_names": list(UNIT_TYPES),
        "entity_names": [[labels[u] for u in ent_unit[i]] for i in range(N)],
        "mixer_token_names": ["env"] + labels,
        "n_clusters": int(n_clusters),
        "cluster_on": "embedding",
        "won": bool(won) if status == "complete" else False,
        "return": float(reward.sum()),
        "length": T,
        "epsilon": 0.0,
        "gamma": 0.99,
        "map": {"width": 32.0, "height": 32.0, "limit": 150},
    }
    arrays = {
        "unit_pos": pos,
        "unit_hp": hp,
        "unit_shield": shield,
        "unit_alive": alive,
        "unit_target": target,
        "unit_hp_max": hp_max,
        "unit_shield_max": sh_max,
        "unit_type": utype,
        "unit_team": team,
        "action": action,
        "avail": avail,
        "q": q,
        "q_chosen": q_chosen,
        "embedding": embedding,
        "role": role,
        "entity_attention": ent_att,
        "mixer_attention": mix_att,
        "reward": reward,
        "q_tot": q_tot,
        "cluster_step": cluster_step,
        "cluster_episode": cluster_episode,
        "cluster_quality": quality,
    }
    return Trace(header=header, arrays=arrays)


def recording_dir(root: str | Path, checkpoint: str, task: str, seed: int) -> Path:
    return Path(root) / f"{checkpoint}-{task}-s{seed}"


def write_recording(root: str | Path, episode: int = 0, **kwargs) -> Path:
    """Save `make_trace(**kwargs)` where the replay runner would; returns the file's path."""
    trace = make_trace(episode=episode, **kwargs)
    h = trace.header
    path = recording_dir(root, h["checkpoint"], h["task"], h["seed"]) / f"episode_{episode:03d}{TRACE_SUFFIX}"
    return save_trace(trace, path)


def write_sample_root(root: str | Path) -> dict[str, Path]:
    """A small recordings folder: a source and an unseen task of one checkpoint, another seed."""
    return {
        "source": write_recording(root, task="MMM", task_kind="source", seed=0),
        "unseen": write_recording(
            root,
            task="MMM1",
            task_kind="unseen",
            seed=1,
            won=False,
            allies=("marauder",) + ("marine",) * 7 + ("medivac",),
            enemies=("marauder",) * 2 + ("marine",) * 7 + ("medivac",),
        ),
        "seed2": write_recording(root, task="MMM", task_kind="source", seed=2),
    }
