"""Shared, population-invariant networks of MCRR (agent embedding, role encoder, Q head)."""

from mcrr_core.nets.agent_net import AgentNet, AgentNetOutput, mlp
from mcrr_core.nets.entity_attention import EntityAttention
from mcrr_core.nets.q_head import UNAVAILABLE_Q, QHead
from mcrr_core.nets.role_encoder import DEFAULT_MOMENTUM_TAU, RoleEncoder, contrastive_role_loss, kmeans_labels

__all__ = [
    "AgentNet",
    "AgentNetOutput",
    "EntityAttention",
    "QHead",
    "RoleEncoder",
    "UNAVAILABLE_Q",
    "DEFAULT_MOMENTUM_TAU",
    "contrastive_role_loss",
    "kmeans_labels",
    "mlp",
]
