"""MCRR's networks joined into one module, with the variant's flags deciding what is used.

agent:   AgentNet      o_i^t, a_i^{t-1}, e_i^{t-1} -> e_i^t (entity attention + GRU), or
         TransformerAgentNet (UPDeT's; variant updet)
role:    RoleEncoder   e_i^t -> z_i^t (+ momentum copy and W)      [role_encoder]
q_head:  QHead         [e_i^t, z_i^t, z_task] -> Q_i over the env's action layout
mixer:   RoleMixer     Q_i, state, z_i^t -> Q_tot (monotone, PIN)
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from ..nets import AgentNet, QHead, RoleEncoder
from ..nets.mixer import RoleMixer
from ..nets.transformer_agent import TransformerAgentNet
from .config import ModelSection, VariantFlags


def chosen_q(q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """q [..., N, A], actions [..., N] int64 -> the Q-values of the chosen actions [..., N]."""
    return torch.gather(q, -1, actions.unsqueeze(-1)).squeeze(-1)


class AgentPass(NamedTuple):
    q: torch.Tensor  # [..., N, 6+S] Q-values in the env's action layout
    embedding: torch.Tensor  # e [..., N, H]
    role: torch.Tensor | None  # z [..., N, role_dim]
    attention: torch.Tensor  # [..., N, heads, E]
    hidden: torch.Tensor  # GRU state after the pass [B, N, H]
    entity_embedding: torch.Tensor  # [..., N, E, H]


def own_input(obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """[..., N, AGENT_OWN_INPUT_DIM]: obs_move, obs_own, prev_action."""
    return torch.cat([obs["obs_move"], obs["obs_own"], obs["prev_action"]], dim=-1)


class MCRRModel(nn.Module):
    def __init__(self, cfg: ModelSection, flags: VariantFlags):
        super().__init__()
        self.flags = flags
        if flags.agent_net == "transformer":
            self.agent = TransformerAgentNet(hidden=cfg.hidden, heads=cfg.heads, depth=cfg.transformer_depth)
        else:
            self.agent = AgentNet(hidden=cfg.hidden, heads=cfg.heads)
        self.role = RoleEncoder(hidden=cfg.hidden, role_dim=cfg.role_dim) if flags.role_encoder else None
        self.q_head = QHead(
            hidden=cfg.hidden,
            role_dim=cfg.role_dim,
            task_dim=cfg.task_dim,
            use_role=flags.role_in_q,
            use_task=flags.task_rep,
        )
        self.mixer = RoleMixer(
            role_dim=cfg.role_dim, embed=cfg.mixer_embed, heads=cfg.mixer_heads, use_role=flags.role_in_mixer
        )

    def _heads(self, out, slot_entity, z_task) -> AgentPass:
        z = self.role(out.embedding) if self.role is not None else None
        q = self.q_head(
            out.embedding,
            out.entity_embedding,
            slot_entity,
            z=z if self.flags.role_in_q else None,
            z_task=z_task if self.flags.task_rep else None,
        )
        return AgentPass(
            q=q,
            embedding=out.embedding,
            role=z,
            attention=out.attention,
            hidden=out.hidden,
            entity_embedding=out.entity_embedding,
        )

    def agent_sequence(
        self,
        obs: dict[str, torch.Tensor],
        slot_entity: torch.Tensor,
        z_task: torch.Tensor | None,
        h0: torch.Tensor | None = None,
    ) -> AgentPass:
        """obs tensors [B, T, N, ...] -> AgentPass with [B, T, N, ...] tensors."""
        out = self.agent.forward_sequence(own_input(obs), obs["obs_entities"], obs["obs_entity_mask"], h0)
        return self._heads(out, slot_entity, z_task)

    def agent_step(
        self,
        obs: dict[str, torch.Tensor],
        slot_entity: torch.Tensor,
        z_task: torch.Tensor | None,
        h: torch.Tensor | None,
    ) -> AgentPass:
        """obs tensors [B, N, ...] -> AgentPass with [B, N, ...] tensors (acting)."""
        out = self.agent.step(own_input(obs), obs["obs_entities"], obs["obs_entity_mask"], h)
        return self._heads(out, slot_entity, z_task)

    def mix(self, q_chosen: torch.Tensor, obs: dict[str, torch.Tensor], role: torch.Tensor | None):
        """q_chosen [..., N] with state tensors [..., ...] -> (Q_tot [...], attention [..., N, 1+N+M])."""
        return self.mixer(
            q_chosen,
            obs["state_env"],
            obs["state_ally"],
            obs["state_enemy"],
            obs["ally_alive"],
            obs["enemy_alive"],
            role if self.flags.role_in_mixer else None,
        )
