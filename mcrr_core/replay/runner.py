"""Replay a checkpoint on a task: greedy (or epsilon) episodes, every step recorded as a trace.

    traces = replay_checkpoint("checkpoints/mcrr-M", "8m", episodes=2, seed=0,
                               out_dir="recordings/mcrr-M-8m-s0")
Sinks (e.g. the Rerun stream in viz_app) receive each finished trace.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..env.combat_env import CombatEnv
from ..env.layout import UNIT_TYPES
from ..learn.collector import epsilon_greedy, obs_tensors
from ..learn.device import module_device
from ..learn.loading import LoadedModel, load_trained
from ..learn.model import chosen_q
from ..learn.transfer import transfer_tasks
from .role_clusters import check_cluster_on, default_cluster_on, episode_clusters, raw_step_labels, step_clusters
from .trace import TRACE_FORMAT, TRACE_SUFFIX, TRACE_VERSION, Trace, save_trace

TraceSink = Callable[[Trace], None]


def unit_labels(env: CombatEnv) -> list[str]:
    N = env.n_agents
    return [f"ally {u} ({n})" if u < N else f"enemy {u - N} ({n})" for u, n in enumerate(env.unit_names)]


def default_out_dir(loaded: LoadedModel, task: str, seed: int, root: str | Path = "recordings") -> Path:
    return Path(root) / f"{loaded.name}-{task}-s{seed}"


def resolve_task_rep(loaded: LoadedModel, task: str, fit_missing: bool, log=print) -> torch.Tensor | None:
    loaded.check_task(task)
    if loaded.has_task_rep(task):
        return loaded.task_rep(task)
    if not fit_missing:
        return loaded.task_rep(task)  # raises the clear "run mcrr transfer" error
    log(
        f"{task} is unseen and {loaded.path} has no fitted representation: fitting it now "
        f"(MATTAR transfer, explainer frozen)"
    )
    transfer_tasks(loaded, [task], log=log)
    return loaded.task_rep(task)


class EpisodeRecorder:
    """Accumulates one episode's per-step records and builds its Trace."""

    def __init__(self, env: CombatEnv, header: dict):
        self.env, self.header = env, header
        self.units: list[dict] = []
        self.raw_labels = np.zeros((0, env.n_agents), np.int64)  # k-means per step, computed once
        self.steps: dict[str, list] = {
            k: []
            for k in (
                "action",
                "avail",
                "q",
                "q_chosen",
                "embedding",
                "role",
                "entity_attention",
                "mixer_attention",
                "reward",
                "q_tot",
                "unit_target",
            )
        }

    def record_units(self) -> None:
        self.units.append(self.env.render_data())

    def record_step(self, **values) -> None:
        for k, v in values.items():
            self.steps[k].append(v)

    def build(self, status: str, won: bool, ret: float, k: int, seed: int) -> Trace:
        env, T = self.env, len(self.steps["action"])
        N = env.n_agents
        u = self.units[: T + 1]
        targets = self.steps["unit_target"] + [np.full(env.n_units, -1)]
        alive_units = np.stack([x["alive"][0] for x in u]).astype(np.uint8)
        emb = np.stack(self.steps["embedding"]).astype(np.float32) if T else np.zeros((0, N, 0), np.float32)
        role = np.stack(self.steps["role"]).astype(np.float32) if T else np.zeros((0, N, 0), np.float32)
        points = role if self.header["cluster_on"] == "role" else emb  # the clustered vector [T, N, D]
        alive_agents = alive_units[:T, :N].astype(bool)
        done = len(self.raw_labels)
        if T > done:  # live rewrites only cluster the new steps
            new = raw_step_labels(points[done:], alive_agents[done:], k, seed + done)
            self.raw_labels = np.concatenate([self.raw_labels, new])
        labels, quality = step_clusters(points, alive_agents, k, raw=self.raw_labels)
        if status == "complete" and T:
            ep_labels = episode_clusters(points, alive_agents, k, seed)
        else:  # the episode-wide clustering is made once, when the episode is complete
            ep_labels = np.full((T, N), -1)
        q = np.stack(self.steps["q"]).astype(np.float32)
        avail = np.stack(self.steps["avail"]).astype(np.uint8)
        arrays = {
            "unit_pos": np.stack([x["pos"][0] for x in u]).astype(np.float32),
            "unit_hp": np.stack([x["hp"][0] for x in u]).astype(np.float32),
            "unit_shield": np.stack([x["shield"][0] for x in u]).astype(np.float32),
            "unit_alive": alive_units,
            "unit_target": np.stack(targets[: T + 1]).astype(np.int32),
            "unit_hp_max": env.units.hp_max.astype(np.float32),
            "unit_shield_max": env.units.shield_max.astype(np.float32),
            "unit_type": env.units.type_id.astype(np.int32),
            "unit_team": env.units.team.astype(np.int32),
            "action": np.stack(self.steps["action"]).astype(np.int32),
            "avail": avail,
            "q": np.where(avail > 0, q, np.nan).astype(np.float32),
            "q_chosen": np.stack(self.steps["q_chosen"]).astype(np.float32),
            "embedding": emb,
            "role": role,
            "entity_attention": np.stack(self.steps["entity_attention"]).astype(np.float32),
            "mixer_attention": np.stack(self.steps["mixer_attention"]).astype(np.float32),
            "reward": np.array(self.steps["reward"], np.float32),
            "q_tot": np.array(self.steps["q_tot"], np.float32),
            "cluster_step": labels.astype(np.int32),
            "cluster_episode": ep_labels.astype(np.int32),
            "cluster_quality": quality.astype(np.float32),
        }
        header = dict(self.header, status=status, n_steps=T, won=bool(won), length=T, **{"return": float(ret)})
        return Trace(header=header, arrays=arrays)


@torch.no_grad()
def replay_checkpoint(
    checkpoint: str | Path | LoadedModel,
    task: str,
    episodes: int = 1,
    seed: int = 0,
    epsilon: float = 0.0,
    out_dir: str | Path | None = None,
    sinks: list[TraceSink] = (),
    live_every: int = 25,
    fit_missing: bool = True,
    cluster_on: str | None = None,
    log=print,
    device: torch.device | None = None,
) -> list[Trace]:
    """cluster_on: "role" (z) or "embedding" (e) for the per-step k-means; None: z when the
    checkpoint has a role encoder, else e. The trace header records it. device: where a
    checkpoint given by path runs (None: the CPU); a LoadedModel runs where its networks are."""
    loaded = checkpoint if isinstance(checkpoint, LoadedModel) else load_trained(checkpoint, device)
    role_width = loaded.cfg.model.role_dim if loaded.model.role is not None else 0
    cluster_on = check_cluster_on(cluster_on or default_cluster_on(role_width), role_width, str(loaded.path))
    z_task = resolve_task_rep(loaded, task, fit_missing, log)
    out = Path(out_dir) if out_dir is not None else default_out_dir(loaded, task, seed)
    env = CombatEnv(loaded.cfg.task_map(task), batch_size=1, seed=seed, auto_reset=False)
    rng = np.random.default_rng(seed)
    model, k = loaded.model, loaded.cfg.train.n_clusters
    device = module_device(model)
    slot_entity = torch.from_numpy(env.slot_entity).to(device)
    z_task = None if z_task is None else z_task.to(device)
    labels = unit_labels(env)
    N = env.n_agents
    entity_names = [[labels[v] for v in env.entity_unit[i]] for i in range(N)]
    task_entry = loaded.checkpoint.task_reps.get(task, {})
    base_header = {
        "format": TRACE_FORMAT,
        "version": TRACE_VERSION,
        "checkpoint": loaded.name,
        "checkpoint_path": str(loaded.path),
        "variant": loaded.cfg.run.variant,
        "series": loaded.series,
        "task": task,
        "task_kind": loaded.task_kind(task),
        "seed": seed,
        "epsilon": epsilon,
        "gamma": loaded.cfg.train.gamma,
        "n_agents": N,
        "n_enemies": env.n_enemies,
        "unit_names": labels,
        "unit_type_names": list(UNIT_TYPES),
        "entity_names": entity_names,
        "mixer_token_names": ["env"] + labels,
        "n_clusters": k,
        "cluster_on": cluster_on,
        "task_weights": task_entry.get("weights"),
        "map": {
            "width": env.map.width,
            "height": env.map.height,
            "limit": env.limit,
            "rules": env.map.describe_rules(),
        },
        "code_version": __version__,
        "created_unix": time.time(),
    }
    traces = []
    for ep in range(episodes):
        start = time.perf_counter()
        obs = env.reset()
        rec = EpisodeRecorder(env, dict(base_header, episode=ep))
        path = out / f"episode_{ep:03d}{TRACE_SUFFIX}"
        hidden, ret = None, 0.0
        rec.record_units()
        while True:
            ot = obs_tensors(obs, device)
            a = model.agent_step(ot, slot_entity, z_task, hidden)
            hidden = a.hidden
            actions = epsilon_greedy(a.q, obs.avail_actions, epsilon, rng)
            act_t = torch.from_numpy(actions).to(device)
            q_chosen = chosen_q(a.q, act_t)  # [1, N]
            alive_q = q_chosen * ot["ally_alive"]
            q_tot, mix_attn = model.mix(alive_q, ot, a.role)
            if device.type != "cpu":  # the recorder reads numpy: one move per step
                a = type(a)(**{name: (None if v is None else v.cpu()) for name, v in a._asdict().items()})
                q_chosen, mix_attn = q_chosen.cpu(), mix_attn.cpu()
            res = env.step(actions)
            ret += float(res.reward[0])
            rec.record_step(
                action=actions[0],
                avail=obs.avail_actions[0],
                q=a.q[0].numpy(),
                q_chosen=q_chosen[0].numpy(),
                embedding=a.embedding[0].numpy(),
                role=(a.role[0].numpy() if a.role is not None else np.zeros((N, 0))),
                entity_attention=a.attention[0].numpy(),
                mixer_attention=mix_attn[0].numpy(),
                reward=float(res.reward[0]),
                q_tot=float(q_tot[0]),
                unit_target=env.target[0].copy(),
            )
            rec.record_units()
            obs = res.obs
            T = len(rec.steps["action"])
            if res.done[0]:
                break
            if live_every and T % live_every == 0:
                save_trace(rec.build("running", False, ret, k, seed), path)
        trace = rec.build("complete", bool(res.won[0]), ret, k, seed)
        save_trace(trace, path)
        for sink in sinks:
            sink(trace)
        traces.append(trace)
        outcome = "won" if res.won[0] else ("time-out" if res.truncated[0] else "lost")
        log(
            f"episode {ep + 1}/{episodes} on {task}: {outcome} in {trace.n_steps} steps, return {ret:.2f} "
            f"({time.perf_counter() - start:.2f} s) -> {path}"
        )
    return traces
