"""Entity-based forward model conditioned on a task representation: the representation explainer.

MATTAR stage of MCRR (Algorithm A1, lines 1-13): each source task k has a fixed representation
``z_k``; a forward model predicts, from the current observations, state and joint action, the
next observations, the next state and the team reward. Its task-dependent parameters come from
a hypernetwork of ``z_task``, so ``z_task`` must "explain" the task's dynamics. At transfer time
the model is frozen and only ``z_new`` is learnt (see ``mcrr_core.learn.transfer``).

Population invariance: every unit is a token and every per-unit function is shared, so the same
weights run on any (N agents, M enemies, E = N - 1 + M entities per agent).

Structure (D = hidden):
* observation branch, per agent i: own token from ``[own_in_i, action_basic_i]``; entity tokens
  from ``[entity_ij, targeted_ij]``; the own token attends over ``[own, visible entities]``
  (own is always a valid key) -> agent token; pair tokens ``[agent_i, entity_ij]`` per entity;
* state branch: env / ally / enemy state tokens (an ally's token carries its action and how many
  allies targeted it, an enemy's how many allies attacked it), one masked self-attention;
* task conditioning: one hypernetwork-generated D->D layer per token family (agent, pair,
  state), ``W(z), b(z) = Hyper(z_task)``;
* heads predict residuals: ``next = current + head(token)`` for own obs, entity features, state
  ally/enemy features; the reward comes from the mean of the state tokens over valid ones.

Choices where the paper is vague: residual targets; loss masks use the *current* visibility
(``entity_mask``) and aliveness, so an entity or unit that disappears must be predicted as
zeros; obs loss = mean over own features + mean over visible entity features; the three terms
are weighted 1:1:1 by default (``loss_weights``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import nn

from mcrr_core.env import layout
from mcrr_core.nets.agent_net import mlp
from mcrr_core.nets.entity_attention import EntityAttention
from mcrr_core.nets.mixer import SharedKeyAttention

OWN_SLICE = slice(layout.MOVE_DIM, layout.MOVE_DIM + layout.OWN_DIM)  # obs_own inside own_in


@dataclass
class TransitionBatch:
    """One time step of B transitions of one task (N agents, M enemies, E = N - 1 + M)."""

    own_in: torch.Tensor  # [B, N, AGENT_OWN_INPUT_DIM=18]  obs_move, obs_own, prev_action
    entities: torch.Tensor  # [B, N, E, ENTITY_DIM=14]
    entity_mask: torch.Tensor  # [B, N, E] bool, visible now
    action_basic: torch.Tensor  # [B, N, PREV_ACTION_DIM=7]  one-hot basic action + targeted flag
    action_target: torch.Tensor  # [B, N, E] float, 1 on the entity the agent targets now
    state_env: torch.Tensor  # [B, STATE_ENV_DIM=1]
    state_ally: torch.Tensor  # [B, N, STATE_ENTITY_DIM=10]
    state_enemy: torch.Tensor  # [B, M, STATE_ENTITY_DIM=10]
    ally_alive: torch.Tensor  # [B, N] bool
    enemy_alive: torch.Tensor  # [B, M] bool
    next_own: torch.Tensor  # [B, N, OWN_DIM=7]  obs_own at t+1
    next_entities: torch.Tensor  # [B, N, E, ENTITY_DIM]  obs_entities at t+1
    next_state_ally: torch.Tensor  # [B, N, STATE_ENTITY_DIM]
    next_state_enemy: torch.Tensor  # [B, M, STATE_ENTITY_DIM]
    reward: torch.Tensor  # [B] team reward r_t
    valid: torch.Tensor | None = None  # [B] bool, False on padding; None = all valid

    @property
    def batch_size(self) -> int:
        return self.own_in.shape[0]

    @property
    def n_agents(self) -> int:
        return self.own_in.shape[1]

    @property
    def n_enemies(self) -> int:
        return self.state_enemy.shape[1]

    def to(self, device) -> TransitionBatch:
        return TransitionBatch(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                for f in fields(self)
            }
        )

    def validate(self) -> None:
        """Raise ValueError on inconsistent shapes (cheap; call once per new data source)."""
        b, n, m = self.batch_size, self.n_agents, self.n_enemies
        e = n - 1 + m
        expected = {
            "own_in": (b, n, layout.AGENT_OWN_INPUT_DIM),
            "entities": (b, n, e, layout.ENTITY_DIM),
            "entity_mask": (b, n, e),
            "action_basic": (b, n, layout.PREV_ACTION_DIM),
            "action_target": (b, n, e),
            "state_env": (b, layout.STATE_ENV_DIM),
            "state_ally": (b, n, layout.STATE_ENTITY_DIM),
            "state_enemy": (b, m, layout.STATE_ENTITY_DIM),
            "ally_alive": (b, n),
            "enemy_alive": (b, m),
            "next_own": (b, n, layout.OWN_DIM),
            "next_entities": (b, n, e, layout.ENTITY_DIM),
            "next_state_ally": (b, n, layout.STATE_ENTITY_DIM),
            "next_state_enemy": (b, m, layout.STATE_ENTITY_DIM),
            "reward": (b,),
        }
        if self.valid is not None:
            expected["valid"] = (b,)
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"TransitionBatch.{name}: shape {got}, expected {shape}")


def encode_actions(actions: torch.Tensor, slot_entity: torch.Tensor, n_entities: int):
    """Population-invariant action encoding.

    actions [*, N] int64 (SMAC layout: 0..5 basic, 6 + j targeted slot j),
    slot_entity [N, S] int64 (entity index per slot, -1 = none)
      -> action_basic [*, N, PREV_ACTION_DIM] (basic one-hot, last column = targeted flag),
         action_target [*, N, E] float (1 on the targeted entity).
    """
    n_basic = layout.N_BASIC_ACTIONS
    targeted = actions >= n_basic  # [*, N]
    basic = torch.nn.functional.one_hot(actions.clamp(max=n_basic - 1), n_basic).float()
    basic = basic * (~targeted).unsqueeze(-1)
    action_basic = torch.cat([basic, targeted.unsqueeze(-1).float()], dim=-1)
    slot = (actions - n_basic).clamp(min=0)  # [*, N]
    n_agents = actions.shape[-1]
    agent_idx = torch.arange(n_agents, device=actions.device).expand_as(actions)
    entity = slot_entity.to(actions.device)[agent_idx, slot]  # [*, N]
    hit = targeted & (entity >= 0)
    action_target = torch.nn.functional.one_hot(entity.clamp(min=0), n_entities).float()
    action_target = action_target * hit.unsqueeze(-1)
    return action_basic, action_target


def targeted_counts(action_target: torch.Tensor, n_agents: int):
    """How many agents target each unit, in global order.

    action_target [B, N, E] with agent i's entity list = other allies (global order, i skipped)
    then enemies (global order), per ``layout`` -> ally_counts [B, N], enemy_counts [B, M].
    """
    n_other = n_agents - 1
    enemy_counts = action_target[..., n_other:].sum(dim=-2)  # [B, M]
    # ally_of[i, e] = global ally index of agent i's e-th ally entity = e + (e >= i)
    i = torch.arange(n_agents, device=action_target.device).unsqueeze(1)
    e = torch.arange(n_other, device=action_target.device).unsqueeze(0)
    ally_of = e + (e >= i).long()  # [N, N-1]
    to_global = torch.nn.functional.one_hot(ally_of, n_agents).to(action_target.dtype)  # [N,N-1,N]
    ally_counts = torch.einsum("bie,iek->bk", action_target[..., :n_other], to_global)
    return ally_counts, enemy_counts


class TaskHyperLinear(nn.Module):
    """A D_in -> D_out linear layer whose weight and bias are generated from ``z_task``.

    forward(x [*, D_in], z_task [task_dim]) -> [*, D_out]
    The output layer's bias is initialised like an ordinary nn.Linear (the task-independent
    part); its weight is scaled by 1/sqrt(D_in) so the generated layer starts well-scaled.
    """

    def __init__(self, task_dim: int, in_dim: int, out_dim: int, hyper_hidden: int = 64):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.hyper = mlp(task_dim, hyper_hidden, in_dim * out_dim + out_dim)
        last = self.hyper[-1]
        with torch.no_grad():
            last.weight.mul_(1.0 / math.sqrt(in_dim))
            base = nn.Linear(in_dim, out_dim)
            last.bias.copy_(torch.cat([base.weight.t().reshape(-1), base.bias]))

    def forward(self, x: torch.Tensor, z_task: torch.Tensor) -> torch.Tensor:
        if z_task.dim() != 1:
            raise ValueError(f"z_task must be [task_dim], got {tuple(z_task.shape)}")
        params = self.hyper(z_task)  # [D_in * D_out + D_out]
        weight = params[: self.in_dim * self.out_dim].view(self.in_dim, self.out_dim)
        bias = params[self.in_dim * self.out_dim :]
        return x @ weight + bias


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over features of the rows where mask [*] is True (0 if none)."""
    m = mask.unsqueeze(-1).to(pred.dtype)
    denom = (m.sum() * pred.shape[-1]).clamp(min=1.0)
    return ((pred - target) ** 2 * m).sum() / denom


class EntityForwardModel(nn.Module):
    """The representation explainer: a z_task-conditioned entity-based forward model.

    forward(batch: TransitionBatch, z_task [task_dim]) -> dict of predictions
        next_own [B, N, OWN_DIM], next_entities [B, N, E, ENTITY_DIM],
        next_state_ally [B, N, SE], next_state_enemy [B, M, SE], reward [B]
    loss(batch, z_task) -> dict of scalar tensors: obs_own, obs_entities, obs, state, reward, total
    """

    def __init__(
        self,
        task_dim: int,
        hidden: int = 64,
        heads: int = 1,
        hyper_hidden: int = 64,
        loss_weights: tuple[float, float, float] = (1.0, 1.0, 1.0),  # obs, state, reward
    ):
        super().__init__()
        d = hidden
        self.task_dim = task_dim
        self.loss_weights = tuple(float(w) for w in loss_weights)
        se, ent = layout.STATE_ENTITY_DIM, layout.ENTITY_DIM
        act = layout.PREV_ACTION_DIM
        # Observation branch.
        self.own_encoder = mlp(layout.AGENT_OWN_INPUT_DIM + act, d, d)
        self.entity_encoder = mlp(ent + 1, d, d)
        self.obs_attention = EntityAttention(d, d, d, heads)  # one query per agent row
        self.agent_merge = nn.Linear(2 * d, d)
        self.pair_merge = nn.Linear(2 * d, d)
        # State branch.
        self.env_encoder = mlp(layout.STATE_ENV_DIM, d, d)
        self.ally_encoder = mlp(se + act + 1, d, d)
        self.enemy_encoder = mlp(se + 1, d, d)
        self.state_attention = SharedKeyAttention(d, d, d, heads)  # every token queries all
        self.state_merge = nn.Linear(2 * d, d)
        # Task-conditioned layers (the hypernetwork of z_task).
        self.task_agent = TaskHyperLinear(task_dim, d, d, hyper_hidden)
        self.task_pair = TaskHyperLinear(task_dim, d, d, hyper_hidden)
        self.task_state = TaskHyperLinear(task_dim, d, d, hyper_hidden)
        # Heads (residual predictions).
        self.own_head = mlp(d, d, layout.OWN_DIM)
        self.entity_head = mlp(d, d, ent)
        self.ally_head = mlp(d, d, se)
        self.enemy_head = mlp(d, d, se)
        self.reward_head = mlp(d, d, 1)

    def forward(self, batch: TransitionBatch, z_task: torch.Tensor) -> dict[str, torch.Tensor]:
        relu = torch.relu
        n, m = batch.n_agents, batch.n_enemies
        # ---- observation branch ----
        own_tok = self.own_encoder(torch.cat([batch.own_in, batch.action_basic], -1))  # [B,N,D]
        ent_tok = self.entity_encoder(torch.cat([batch.entities, batch.action_target.unsqueeze(-1)], -1))  # [B,N,E,D]
        keys = torch.cat([own_tok.unsqueeze(2), ent_tok], dim=2)  # [B,N,1+E,D]
        key_mask = torch.cat([torch.ones_like(batch.entity_mask[..., :1]), batch.entity_mask], -1)
        rel, _ = self.obs_attention(own_tok, keys, key_mask.bool())  # [B,N,D]
        agent = relu(self.agent_merge(torch.cat([own_tok, rel], -1)))  # [B,N,D]
        agent_h = relu(self.task_agent(agent, z_task))  # [B,N,D]
        pair = relu(self.pair_merge(torch.cat([agent.unsqueeze(2).expand_as(ent_tok), ent_tok], -1)))  # [B,N,E,D]
        pair_h = relu(self.task_pair(pair, z_task))  # [B,N,E,D]

        # ---- state branch ----
        ally_cnt, enemy_cnt = targeted_counts(batch.action_target, n)  # [B,N], [B,M]
        s_tokens = torch.cat(
            [
                self.env_encoder(batch.state_env).unsqueeze(1),  # [B,1,D]
                self.ally_encoder(
                    torch.cat([batch.state_ally, batch.action_basic, ally_cnt.unsqueeze(-1)], -1)
                ),  # [B,N,D]
                self.enemy_encoder(torch.cat([batch.state_enemy, enemy_cnt.unsqueeze(-1)], -1)),
            ],
            dim=1,
        )  # [B, 1+N+M, D]
        s_mask = torch.cat(
            [torch.ones_like(batch.ally_alive[:, :1]), batch.ally_alive, batch.enemy_alive], dim=1
        ).bool()  # [B, 1+N+M]
        ctx, _ = self.state_attention(s_tokens, s_tokens, s_mask)
        s_h = relu(self.task_state(relu(self.state_merge(torch.cat([s_tokens, ctx], -1))), z_task))
        sm = s_mask.unsqueeze(-1).to(s_h.dtype)
        pooled = (s_h * sm).sum(1) / sm.sum(1)  # [B, D]; env token keeps the count >= 1

        return {
            "next_own": batch.own_in[..., OWN_SLICE] + self.own_head(agent_h),
            "next_entities": batch.entities + self.entity_head(pair_h),
            "next_state_ally": batch.state_ally + self.ally_head(s_h[:, 1 : 1 + n]),
            "next_state_enemy": batch.state_enemy + self.enemy_head(s_h[:, 1 + n : 1 + n + m]),
            "reward": self.reward_head(pooled).squeeze(-1),
        }

    def loss(self, batch: TransitionBatch, z_task: torch.Tensor) -> dict[str, torch.Tensor]:
        pred = self(batch, z_task)
        valid = (
            torch.ones(batch.batch_size, dtype=torch.bool, device=batch.reward.device)
            if batch.valid is None
            else batch.valid.bool()
        )  # [B]
        ally_alive = batch.ally_alive.bool() & valid[:, None]  # [B, N]
        enemy_alive = batch.enemy_alive.bool() & valid[:, None]  # [B, M]
        visible = batch.entity_mask.bool() & valid[:, None, None]  # [B, N, E]
        obs_own = masked_mse(pred["next_own"], batch.next_own, ally_alive)
        obs_entities = masked_mse(pred["next_entities"], batch.next_entities, visible)
        obs = obs_own + obs_entities
        state = masked_mse(pred["next_state_ally"], batch.next_state_ally, ally_alive) + masked_mse(
            pred["next_state_enemy"], batch.next_state_enemy, enemy_alive
        )
        reward = masked_mse(pred["reward"].unsqueeze(-1), batch.reward.unsqueeze(-1), valid)
        w_obs, w_state, w_reward = self.loss_weights
        total = w_obs * obs + w_state * state + w_reward * reward
        return {
            "obs_own": obs_own,
            "obs_entities": obs_entities,
            "obs": obs,
            "state": state,
            "reward": reward,
            "total": total,
        }
