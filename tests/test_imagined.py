"""REFIL's imagined learning (variant refil): the random groups, the masks they make, the
imagined mixer, and the combined loss against its parts."""

import copy

import numpy as np
import pytest
import torch

from mcrr_core.learn.imagined import (
    AGENT_INPUTS,
    entity_units,
    group_observation_masks,
    imagined_q_tot,
    sample_unit_groups,
)
from mcrr_core.learn.learner import Learner
from mcrr_core.learn.model import MCRRModel
from mcrr_core.learn.td_loss import masked_td_error_sum
from mcrr_core.learn.trainer import Trainer
from tests.test_mixer import make_inputs, make_mixer
from tests.test_training import quiet, tiny_config


def test_entity_units_follow_the_observation_order():
    # 3 agents, 2 enemies: agent i sees the other allies in global order, then enemies 3, 4.
    assert entity_units(3, 2).tolist() == [[1, 2, 3, 4], [0, 2, 3, 4], [0, 1, 3, 4]]


def test_groups_are_per_episode_and_seeded():
    a = sample_unit_groups(64, 7, torch.Generator().manual_seed(5))
    b = sample_unit_groups(64, 7, torch.Generator().manual_seed(5))
    assert a.shape == (64, 7) and a.dtype == torch.bool and torch.equal(a, b)
    # p ~ U(0, 1) per episode: some episodes are split, and the share of group A varies.
    share = a.float().mean(1)
    assert share.min() < 0.3 and share.max() > 0.7


def test_within_and_interact_split_the_visible_entities():
    b, t, n, m = 4, 3, 3, 2
    g = torch.Generator().manual_seed(1)
    visible = torch.rand(b, t, n, n - 1 + m, generator=g) < 0.7
    group = sample_unit_groups(b, n + m, g)
    within, interact = group_observation_masks(visible, group)
    assert torch.equal(within | interact, visible) and not (within & interact).any()
    units = entity_units(n, m)
    for bi in range(b):
        for i in range(n):
            for e in range(n - 1 + m):
                same = bool(group[bi, units[i, e]] == group[bi, i])
                assert torch.equal(within[bi, :, i, e], visible[bi, :, i, e] & same)


@pytest.mark.parametrize("n,m", [(3, 3), (10, 12)])
def test_imagined_mixer_is_monotone_in_all_2n_utilities(n, m):
    mixer = make_mixer(use_role=False)
    inp = make_inputs(16, n, m, seed=n)
    inp.pop("role")
    inp.pop("q_chosen")
    q = torch.randn(16, 2 * n, requires_grad=True)
    group = sample_unit_groups(16, n + m, torch.Generator().manual_seed(n))
    q_tot = mixer.imagined(q[:, :n], q[:, n:], **inp, unit_group=group)
    assert q_tot.shape == (16,) and torch.isfinite(q_tot).all()
    (grad,) = torch.autograd.grad(q_tot.sum(), q)
    alive = inp["ally_alive"].repeat(1, 2)
    assert (grad >= 0).all() and (grad[alive] > 0).any() and (grad[~alive] == 0).all()


def refil_batch():
    trainer = Trainer(tiny_config("refil", ("3m", "4m"), steps=600), "/nonexistent-unused", log=quiet)
    slot = trainer.tasks[1]
    slot.collector.collect(trainer.model, None, 1.0, 8, slot.buffer)
    return trainer, slot, slot.buffer.batch(np.arange(6))


def test_an_agent_within_its_group_ignores_the_other_group():
    trainer, slot, batch = refil_batch()
    model, obs = trainer.model, batch.obs
    n, m = obs["ally_alive"].shape[-1], obs["enemy_alive"].shape[-1]
    group = torch.zeros(batch.actions.shape[0], n + m, dtype=torch.bool)
    group[:, n:] = True  # allies in one group, enemies in the other
    # What the enemies look like changes: the allies' "within" pass (masks and zeroed features
    # as imagined_q_tot builds them) does not see it; the imagined Q_tot does, by "interact".
    changed = dict(obs, obs_entities=obs["obs_entities"].clone())
    changed["obs_entities"][..., n - 1 :, :] += 1.0
    within, _ = group_observation_masks(obs["obs_entity_mask"], group)

    def within_q(o):
        seen = {k: o[k] for k in AGENT_INPUTS}
        seen.update(obs_entity_mask=within, obs_entities=o["obs_entities"] * within.unsqueeze(-1))
        return model.agent_sequence(seen, slot.slot_entity, None).q

    torch.testing.assert_close(within_q(obs), within_q(changed))
    base = imagined_q_tot(model, obs, batch.actions, slot.slot_entity, None, group)
    assert not torch.allclose(base, imagined_q_tot(model, changed, batch.actions, slot.slot_entity, None, group))


@pytest.mark.parametrize("weight", [0.0, 0.5, 1.0])
def test_refil_loss_is_the_weighted_sum_of_its_parts(weight):
    """(1 - w) TD(Q_tot) + w TD(imagined Q_tot), both against the same targets; at w = 0 the
    refil update is the plain QMIX update of the same network (variant qmix's code path)."""
    trainer, slot, batch = refil_batch()
    cfg = copy.deepcopy(trainer.cfg.train)
    cfg.imagined_weight = weight
    learner = Learner(trainer.model, cfg, seed=3)
    gen = lambda: torch.Generator().manual_seed(11)  # noqa: E731
    td_refil, _, _ = learner._td_chunk(batch, slot.slot_entity, None, gen())

    plain = MCRRModel(trainer.cfg.model, tiny_config("qmix", ("4m",)).flags)
    plain.load_state_dict(trainer.model.state_dict())
    plain_learner = Learner(plain, cfg, seed=3)
    plain_learner.target.load_state_dict(learner.target.state_dict())
    td_plain, _, _ = plain_learner._td_chunk(batch, slot.slot_entity, None, gen())
    if weight == 0.0:
        torch.testing.assert_close(td_refil, td_plain)
        return
    # the imagined part by hand, with the groups the learner drew and the same targets
    n_units = batch.obs["ally_alive"].shape[-1] + batch.obs["enemy_alive"].shape[-1]
    group = sample_unit_groups(batch.actions.shape[0], n_units, gen())
    q_imagined = imagined_q_tot(trainer.model, batch.obs, batch.actions, slot.slot_entity, None, group)
    y = _targets(plain_learner, batch, slot.slot_entity)
    expected = (1 - weight) * td_plain + weight * masked_td_error_sum(q_imagined, y, batch.filled)
    torch.testing.assert_close(td_refil, expected)


def _targets(learner, batch, slot_entity):
    """TD targets as Learner._td_chunk makes them (double Q, target mixer, one-step)."""
    with torch.no_grad():
        online = learner.model.agent_sequence(batch.obs, slot_entity, None)
    return learner.td_targets(batch, online.q, slot_entity, None)


def test_imagined_weight_out_of_range_is_refused():
    cfg = tiny_config("refil", ("3m",))
    cfg.train.imagined_weight = 1.5
    with pytest.raises(ValueError, match=r"train.imagined_weight: expected a number in \[0, 1\], got 1.5"):
        cfg.validate()
