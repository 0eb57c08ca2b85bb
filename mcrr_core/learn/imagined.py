"""REFIL's imagined learning (Iqbal et al., ICML 2021) for the ``refil`` variant.

Once per episode of a sample the units (allies then enemies) are split at random into two
groups: a probability p ~ U(0, 1) per episode, then each unit is in group A with probability p
(REFIL's split). Each agent is then run twice more over the episode:

* **within**: it observes only the entities of its own group,
* **interact**: it observes only the entities of the other group,

(an entity it does not observe is masked in the attention and its features are zeroed, as the
simulator does for an entity out of sight). The 2N utilities of the chosen actions are mixed
by ``RoleMixer.imagined`` and regressed on the same TD targets as the real Q_tot; the loss is
``(1 - w) TD + w imagined TD`` with w = ``train.imagined_weight`` (REFIL's lambda, 0.5).
"""

from __future__ import annotations

from functools import cache

import torch

from .model import MCRRModel, chosen_q

AGENT_INPUTS = ("obs_move", "obs_own", "prev_action", "obs_entities", "obs_entity_mask")


def sample_unit_groups(batch: int, n_units: int, generator: torch.Generator) -> torch.Tensor:
    """[batch, n_units] bool: True = group A. One split per episode (constant over its steps)."""
    p = torch.rand(batch, 1, generator=generator)
    return torch.rand(batch, n_units, generator=generator) < p


@cache
def entity_units(n_agents: int, n_enemies: int) -> torch.Tensor:
    """[N, E] int64: the unit index (allies 0..N-1, then enemies N..N+M-1) of each entity of each
    agent's observation (other allies in global order with itself skipped, then the enemies).
    Cached per map size (built by a Python loop; every refil update needs it); do not modify."""
    allies = torch.arange(n_agents)
    other = torch.stack([torch.cat([allies[:i], allies[i + 1 :]]) for i in range(n_agents)])  # [N, N-1]
    enemies = (n_agents + torch.arange(n_enemies)).expand(n_agents, n_enemies)  # [N, M]
    return torch.cat([other, enemies], dim=1)


def group_observation_masks(
    obs_entity_mask: torch.Tensor, unit_group: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """obs_entity_mask [B, T, N, E] bool, unit_group [B, N+M] bool -> (within, interact), each
    [B, T, N, E]: the visible entities in the agent's own group, and in the other one."""
    n_agents = obs_entity_mask.shape[2]
    units = entity_units(n_agents, unit_group.shape[1] - n_agents).to(unit_group.device)  # [N, E]
    entity_group = unit_group[:, units]  # [B, N, E]
    same = (entity_group == unit_group[:, :n_agents].unsqueeze(-1)).unsqueeze(1)  # [B, 1, N, E]
    visible = obs_entity_mask.bool()
    return visible & same, visible & ~same


def imagined_q_tot(
    model: MCRRModel,
    obs: dict[str, torch.Tensor],
    actions: torch.Tensor,
    slot_entity: torch.Tensor,
    z_task: torch.Tensor | None,
    unit_group: torch.Tensor,
) -> torch.Tensor:
    """Imagined Q_tot [B, T] of the taken actions [B, T, N] (obs tensors [B, T+1, ...])."""
    within, interact = group_observation_masks(obs["obs_entity_mask"], unit_group)
    masks = torch.cat([within, interact])  # [2B, T+1, N, E]
    twice = {k: torch.cat([obs[k], obs[k]]) for k in AGENT_INPUTS}
    twice["obs_entity_mask"] = masks
    twice["obs_entities"] = twice["obs_entities"] * masks.unsqueeze(-1)
    out = model.agent_sequence(twice, slot_entity, z_task)
    chosen = chosen_q(out.q[:, :-1], torch.cat([actions, actions]))
    q_within, q_interact = chosen.chunk(2)  # [B, T, N] each
    t = actions.shape[1]
    group = unit_group.unsqueeze(1).expand(-1, t, -1)  # [B, T, N+M]
    role = None if out.role is None else out.role[:, :-1].chunk(2)[0]
    return model.mixer.imagined(
        q_within,
        q_interact,
        obs["state_env"][:, :-1],
        obs["state_ally"][:, :-1],
        obs["state_enemy"][:, :-1],
        obs["ally_alive"][:, :-1],
        obs["enemy_alive"][:, :-1],
        group,
        role if model.flags.role_in_mixer else None,
    )
