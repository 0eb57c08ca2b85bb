"""Attention role-collaboration mixer: MCRR's population-invariant (PIN) mixing network.

Paper section 3 (Figure 1a/1b) with REFIL's population-invariant mixer as the template:

* the global state is split into ``s_env`` [1 token], ``S_ally`` [N tokens] and ``S_enemy``
  [M tokens]; each part has its own small encoder into a common ``embed`` space;
* agent i's query comes from ``[ally token_i, z_i]`` (its role representation is the "dynamic
  index"); it attends over all state tokens with ``softmax(q k^T / sqrt(d)) v``, dead units
  masked (the env token is always valid, so no row is empty) -> ``h_i``;
* hypernetworks: ``w1_i = |MLP(h_i)|`` [embed] per agent, and from the mean of ``h_i`` over
  alive agents ``b1`` [embed], ``w2 = |.|`` [embed], ``b2`` (scalar, small MLP);
* ``Q_tot = w2^T elu(sum_i w1_i Q_i + b1) + b2``.

Monotone in every ``Q_i`` (``w1, w2 >= 0`` and ``elu`` is increasing) and independent of N, M
and of the order of agents and enemies.

Choices where the paper is vague:
* dead (or padded) agents get ``w1_i = 0`` and are left out of the pooled mean, as REFIL does
  for inactive agents; their Q (the forced no-op) carries no decision, and padding with dead
  units then leaves ``Q_tot`` unchanged;
* multi-head attention returns the attention weights averaged over heads (still a
  distribution over state tokens per agent);
* ``use_role=False`` drops ``z_i`` from the query: the paper's "w/o Role" ablation and the
  ``mattar``/``qmix`` variants.

``SharedKeyAttention`` is the attention used here: many queries (the N agents) over ONE shared
token set per row. ``mcrr_core.nets.entity_attention.EntityAttention`` computes keys/values per
query row, so using it here means expanding the state tokens over agents and projecting them N
times: measured 18x slower (fwd+bwd, 960 rows, N=10, 23 tokens, width 32, one CPU thread).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from mcrr_core.env import layout
from mcrr_core.nets.agent_net import mlp


class SharedKeyAttention(nn.Module):
    """Multi-head scaled dot-product attention of a set of queries over one masked token set.

    forward(queries [*, Q, query_dim], tokens [*, T, token_dim], key_mask [*, T] or [*, Q, T] bool)
      -> out [*, Q, embed], weights [*, Q, T] (mean over heads; exactly 0 on masked keys).
    A key mask with a Q dim gives every query its own set of keys (REFIL's imagined groups).
    A row with no valid key gets all-zero weights and a zero attended value (callers here
    always keep one valid key, so this is only a guard against NaN).
    """

    def __init__(self, query_dim: int, token_dim: int, embed: int, heads: int = 1):
        super().__init__()
        if embed % heads != 0:
            raise ValueError(f"embed ({embed}) must be divisible by heads ({heads})")
        self.heads = heads
        self.head_dim = embed // heads
        self.q = nn.Linear(query_dim, embed)
        self.k = nn.Linear(token_dim, embed)
        self.v = nn.Linear(token_dim, embed)
        self.out = nn.Linear(embed, embed)

    def forward(self, queries: torch.Tensor, tokens: torch.Tensor, key_mask: torch.Tensor):
        lead = queries.shape[:-2]
        n_q, n_t = queries.shape[-2], tokens.shape[-2]
        h, d = self.heads, self.head_dim
        # [*, H, Q|T, d]
        q = self.q(queries).view(*lead, n_q, h, d).transpose(-3, -2)
        k = self.k(tokens).view(*lead, n_t, h, d).transpose(-3, -2)
        v = self.v(tokens).view(*lead, n_t, h, d).transpose(-3, -2)
        logits = q @ k.transpose(-1, -2) / math.sqrt(d)  # [*, H, Q, T]
        per_query = key_mask.dim() == queries.dim()
        valid = key_mask.unsqueeze(-3) if per_query else key_mask.unsqueeze(-2).unsqueeze(-3)  # [*, 1, Q|1, T]
        # finfo.min (not -inf) keeps all-masked rows finite; exp(min - max) is exactly 0.
        logits = logits.masked_fill(~valid, torch.finfo(logits.dtype).min)
        weights = torch.softmax(logits, dim=-1) * valid  # [*, H, Q, T]
        attended = (weights @ v).transpose(-3, -2).reshape(*lead, n_q, h * d)  # [*, Q, embed]
        return self.out(attended), weights.mean(dim=-3)


class RoleMixer(nn.Module):
    """Population-invariant monotone mixer with a role-indexed attention over state entities.

    forward(q_chosen [*, N], state_env [*, ENV], state_ally [*, N, SE], state_enemy [*, M, SE],
            ally_alive [*, N] bool, enemy_alive [*, M] bool, role [*, N, role_dim] | None)
      -> q_tot [*], attention [*, N, 1 + N + M]
    ``*`` is any leading shape (e.g. [B] or [B, T]). Attention columns are ordered
    (env, allies in global order, enemies in global order).
    """

    def __init__(
        self,
        state_entity_dim: int = layout.STATE_ENTITY_DIM,
        state_env_dim: int = layout.STATE_ENV_DIM,
        role_dim: int = 32,
        embed: int = 32,
        heads: int = 1,
        use_role: bool = True,
        hypernet_hidden: int = 64,
    ):
        super().__init__()
        self.use_role = use_role
        self.role_dim = role_dim
        self.embed = embed
        # Separate encoders per state part (paper: "extract key representations from each part").
        self.env_encoder = mlp(state_env_dim, embed, embed)
        self.ally_encoder = mlp(state_entity_dim, embed, embed)
        self.enemy_encoder = mlp(state_entity_dim, embed, embed)
        query_in = embed + (role_dim if use_role else 0)
        self.query_net = nn.Sequential(nn.Linear(query_in, embed), nn.ReLU())
        self.attention = SharedKeyAttention(embed, embed, embed, heads)
        # Hypernetworks.
        self.hyper_w1 = mlp(embed, hypernet_hidden, embed)  # per agent, |.|
        self.hyper_b1 = nn.Linear(embed, embed)  # pooled
        self.hyper_w2 = mlp(embed, hypernet_hidden, embed)  # pooled, |.|
        self.hyper_b2 = mlp(embed, embed, 1)  # pooled, state value V(s) as in QMIX

    def forward(
        self,
        q_chosen: torch.Tensor,
        state_env: torch.Tensor,
        state_ally: torch.Tensor,
        state_enemy: torch.Tensor,
        ally_alive: torch.Tensor,
        enemy_alive: torch.Tensor,
        role: torch.Tensor | None = None,
    ):
        if self.use_role and role is None:
            raise ValueError("RoleMixer(use_role=True) needs the role representations")
        lead = q_chosen.shape[:-1]
        n_agents = q_chosen.shape[-1]
        queries, tokens, key_mask, alive = self._encode(
            state_env, state_ally, state_enemy, ally_alive, enemy_alive, role
        )
        h, attn = self.attention(queries, tokens, key_mask)  # [L,N,D], [L,N,T]
        q_tot = self._mix(q_chosen.reshape(-1, n_agents), h, alive, h, alive)
        return q_tot.reshape(lead), attn.reshape(*lead, n_agents, attn.shape[-1])

    def imagined(
        self,
        q_within: torch.Tensor,
        q_interact: torch.Tensor,
        state_env: torch.Tensor,
        state_ally: torch.Tensor,
        state_enemy: torch.Tensor,
        ally_alive: torch.Tensor,
        enemy_alive: torch.Tensor,
        unit_group: torch.Tensor,
        role: torch.Tensor | None = None,
    ):
        """REFIL's imagined Q_tot (variant refil): the 2N utilities of agents that see only their
        own group (``q_within``) or only the other group (``q_interact``), both [*, N], mixed with
        per-agent weights w1 whose attention reads the same groups of state tokens; b1, w2, b2
        come from the full state as in ``forward``. unit_group [*, N+M] bool: the group of every
        ally then every enemy. Returns Q_tot [*]; monotone in all 2N utilities."""
        lead = q_within.shape[:-1]
        n_agents = q_within.shape[-1]
        queries, tokens, key_mask, alive = self._encode(
            state_env, state_ally, state_enemy, ally_alive, enemy_alive, role
        )
        h, _ = self.attention(queries, tokens, key_mask)  # [L, N, D]: pooled weights from the full state
        group = unit_group.reshape(-1, unit_group.shape[-1])  # [L, N+M]
        same = group[:, :n_agents].unsqueeze(-1) == group.unsqueeze(1)  # [L, N, N+M]
        env_valid = torch.ones_like(same[..., :1])
        unit_valid = key_mask[:, 1:].unsqueeze(1)  # [L, 1, N+M]
        within = torch.cat([env_valid, same & unit_valid], dim=-1)  # [L, N, 1+N+M]
        interact = torch.cat([env_valid, ~same & unit_valid], dim=-1)
        h_groups, _ = self.attention(
            torch.cat([queries, queries], dim=1), tokens, torch.cat([within, interact], dim=1)
        )  # [L, 2N, D]
        q = torch.cat([q_within.reshape(-1, n_agents), q_interact.reshape(-1, n_agents)], dim=1)
        q_tot = self._mix(q, h_groups, torch.cat([alive, alive], dim=1), h, alive)
        return q_tot.reshape(lead)

    def _encode(self, state_env, state_ally, state_enemy, ally_alive, enemy_alive, role):
        """Flatten leading dims to L; -> queries [L, N, D], tokens [L, 1+N+M, D], key_mask
        [L, 1+N+M] bool (env token always valid, dead units masked), alive [L, N, 1] float."""
        n_agents, n_enemies = state_ally.shape[-2], state_enemy.shape[-2]
        state_env = state_env.reshape(-1, 1, state_env.shape[-1])  # [L, 1, ENV]
        state_ally = state_ally.reshape(-1, n_agents, state_ally.shape[-1])  # [L, N, SE]
        state_enemy = state_enemy.reshape(-1, n_enemies, state_enemy.shape[-1])  # [L, M, SE]
        ally_alive = ally_alive.reshape(-1, n_agents).bool()  # [L, N]
        enemy_alive = enemy_alive.reshape(-1, n_enemies).bool()  # [L, M]

        ally_tok = self.ally_encoder(state_ally)  # [L, N, D]
        tokens = torch.cat([self.env_encoder(state_env), ally_tok, self.enemy_encoder(state_enemy)], dim=1)
        env_valid = torch.ones_like(ally_alive[:, :1])
        key_mask = torch.cat([env_valid, ally_alive, enemy_alive], dim=1)  # [L, 1+N+M]

        query_in = ally_tok
        if self.use_role:
            query_in = torch.cat([ally_tok, role.reshape(-1, n_agents, self.role_dim)], dim=-1)
        alive = ally_alive.unsqueeze(-1).to(ally_tok.dtype)  # [L, N, 1]
        return self.query_net(query_in), tokens, key_mask, alive

    def _mix(
        self, q: torch.Tensor, h_w1: torch.Tensor, alive_w1: torch.Tensor, h: torch.Tensor, alive: torch.Tensor
    ) -> torch.Tensor:
        """Q_tot [L] of utilities q [L, U] with w1 from h_w1 [L, U, D] (alive_w1 [L, U, 1]) and the
        pooled hypernetworks from h [L, N, D] over the living agents (alive [L, N, 1])."""
        w1 = torch.abs(self.hyper_w1(h_w1)) * alive_w1  # [L, U, D]; dead agents do not mix
        pooled = (h * alive).sum(1) / alive.sum(1).clamp(min=1.0)  # [L, D]
        b1 = self.hyper_b1(pooled)  # [L, D]
        w2 = torch.abs(self.hyper_w2(pooled))  # [L, D]
        b2 = self.hyper_b2(pooled).squeeze(-1)  # [L]
        hidden = F.elu(torch.einsum("lu,lud->ld", q, w1) + b1)  # [L, D]
        return (hidden * w2).sum(-1) + b2  # [L]
