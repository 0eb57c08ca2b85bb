"""Representation explainer + transfer: task representations identify which source task new
data comes from (MATTAR's claim that z_new = sum_k w_k z_k with w on the simplex recovers task
similarity)."""

import pytest
import torch

from mcrr_core.env import layout
from mcrr_core.learn.transfer import (
    fit_simplex_weights,
    orthogonal_task_representations,
    train_explainer_step,
)
from mcrr_core.nets.forward_model import (
    EntityForwardModel,
    TransitionBatch,
    encode_actions,
    targeted_counts,
)

OWN, ENT, SE = layout.OWN_DIM, layout.ENTITY_DIM, layout.STATE_ENTITY_DIM


def synthetic_task(k: int):
    """Task k's linear dynamics: next = x @ A_k for own / entity / state features, reward c_k."""
    g = torch.Generator().manual_seed(1000 + k)
    sign = [1.0, -1.0, 0.0][k]  # identity, reflection, and a fresh random map

    def linear_map(dim):
        if sign != 0.0:
            return sign * torch.eye(dim)
        q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=g))
        return q

    return {
        "own": linear_map(OWN),
        "ent": linear_map(ENT),
        "state": linear_map(SE),
        "c": torch.randn(SE, generator=g) * 1.5,
    }


def synthetic_batch(task, b, n, m, gen, noise=0.01) -> TransitionBatch:
    e = n - 1 + m
    ally_alive = torch.rand(b, n, generator=gen) > 0.2
    enemy_alive = torch.rand(b, m, generator=gen) > 0.2
    mask = (torch.rand(b, n, e, generator=gen) > 0.3) & ally_alive.unsqueeze(-1)
    entities = torch.randn(b, n, e, ENT, generator=gen) * mask.unsqueeze(-1)
    own_in = torch.randn(b, n, layout.AGENT_OWN_INPUT_DIM, generator=gen)
    own = own_in[..., layout.MOVE_DIM : layout.MOVE_DIM + OWN]
    actions = torch.randint(0, layout.N_BASIC_ACTIONS + m, (b, n), generator=gen)
    slot_entity = (n - 1 + torch.arange(m)).expand(n, m)  # attack slots address enemies
    action_basic, action_target = encode_actions(actions, slot_entity, e)
    state_ally = torch.randn(b, n, SE, generator=gen)
    state_enemy = torch.randn(b, m, SE, generator=gen)
    eps = lambda *shape: noise * torch.randn(*shape, generator=gen)
    return TransitionBatch(
        own_in=own_in,
        entities=entities,
        entity_mask=mask,
        action_basic=action_basic,
        action_target=action_target,
        state_env=torch.rand(b, 1, generator=gen),
        state_ally=state_ally,
        state_enemy=state_enemy,
        ally_alive=ally_alive,
        enemy_alive=enemy_alive,
        next_own=own @ task["own"] + eps(b, n, OWN),
        next_entities=entities @ task["ent"] + eps(b, n, e, ENT),
        next_state_ally=state_ally @ task["state"] + eps(b, n, SE),
        next_state_enemy=state_enemy @ task["state"] + eps(b, m, SE),
        reward=(state_ally @ task["c"]).mean(-1) + eps(b),
    )


def test_orthogonal_representations_are_orthonormal_and_seeded():
    reps = orthogonal_task_representations(5, 8, seed=3)
    assert reps.shape == (5, 8)
    torch.testing.assert_close(reps @ reps.t(), torch.eye(5), atol=1e-6, rtol=0)
    torch.testing.assert_close(reps, orthogonal_task_representations(5, 8, seed=3))
    assert not torch.allclose(reps, orthogonal_task_representations(5, 8, seed=4))
    square = orthogonal_task_representations(4, 4, seed=0)  # dim == n_tasks is allowed
    torch.testing.assert_close(square @ square.t(), torch.eye(4), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="dim >= n_tasks"):
        orthogonal_task_representations(5, 4, seed=0)


def test_action_encoding_and_targeted_counts_follow_the_entity_layout():
    n, m = 3, 2  # agent i's entities: the other 2 allies (global order), then enemies 0, 1
    slot_entity = torch.tensor([[2, 3], [2, 3], [0, 1]])  # agent 2 is a medivac healing allies
    actions = torch.tensor([[layout.STOP, 6 + 1, 6 + 1]])
    basic, target = encode_actions(actions, slot_entity, n - 1 + m)
    assert basic.tolist() == [[[0, 1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 0, 1]]]
    assert target[0].tolist() == [[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 0, 0]]
    ally_cnt, enemy_cnt = targeted_counts(target, n)
    assert ally_cnt.tolist() == [[0, 1, 0]]  # agent 2's ally entity 1 is global ally 1
    assert enemy_cnt.tolist() == [[0, 1]]


def test_forward_model_is_population_and_permutation_invariant():
    torch.manual_seed(0)
    model = EntityForwardModel(task_dim=4, hidden=16, hyper_hidden=16)
    z = orthogonal_task_representations(3, 4, seed=0)[1]
    task = synthetic_task(0)
    for n, m in [(3, 3), (10, 12)]:
        batch = synthetic_batch(task, 4, n, m, torch.Generator().manual_seed(n))
        batch.validate()
        pred = model(batch, z)
        assert pred["next_entities"].shape == (4, n, n - 1 + m, ENT)
        assert pred["next_state_enemy"].shape == (4, m, SE) and pred["reward"].shape == (4,)
    # Permuting enemies (state order and each agent's enemy entities) permutes the predictions.
    n, m = 3, 4
    batch = synthetic_batch(task, 4, n, m, torch.Generator().manual_seed(5))
    perm = torch.randperm(m, generator=torch.Generator().manual_seed(0))
    ent_perm = torch.cat([torch.arange(n - 1), n - 1 + perm])
    permuted = TransitionBatch(
        **{
            **batch.__dict__,
            "entities": batch.entities[:, :, ent_perm],
            "entity_mask": batch.entity_mask[:, :, ent_perm],
            "action_target": batch.action_target[:, :, ent_perm],
            "state_enemy": batch.state_enemy[:, perm],
            "enemy_alive": batch.enemy_alive[:, perm],
        }
    )
    p, q = model(batch, z), model(permuted, z)
    torch.testing.assert_close(q["reward"], p["reward"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(q["next_state_enemy"], p["next_state_enemy"][:, perm], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(q["next_entities"], p["next_entities"][:, :, ent_perm], rtol=1e-5, atol=1e-5)


def test_loss_ignores_invisible_entities_and_padding():
    torch.manual_seed(0)
    model = EntityForwardModel(task_dim=4, hidden=16, hyper_hidden=16)
    z = torch.zeros(4)
    batch = synthetic_batch(synthetic_task(1), 6, 3, 3, torch.Generator().manual_seed(0))
    base = model.loss(batch, z)
    junk = batch.next_entities.clone()
    junk[~batch.entity_mask] = 1e3  # targets of entities not visible now are not scored
    valid = torch.tensor([True] * 5 + [False])
    padded_reward = batch.reward.clone()
    padded_reward[5] = 1e3
    changed = model.loss(TransitionBatch(**{**batch.__dict__, "next_entities": junk}), z)
    torch.testing.assert_close(changed["obs"], base["obs"])
    pad = model.loss(TransitionBatch(**{**batch.__dict__, "reward": padded_reward, "valid": valid}), z)
    assert pad["reward"] < 1e2
    assert set(base) >= {"obs", "state", "reward", "total"}


@pytest.fixture
def one_thread():
    """Tiny tensors: one intra-op thread is faster, and fair to a shared 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_simplex_weights_identify_the_source_task_of_new_data(one_thread):
    """Train the explainer on 3 source tasks with orthogonal reps; fresh data of task k gets
    its largest simplex weight (> 0.5) on source task k. Model stays frozen during the fit.
    (Control, not run here: training all 3 tasks with the same rep gives weights unrelated to k.)"""
    torch.manual_seed(0)
    n_tasks, task_dim, b, n, m = 3, 4, 32, 3, 3
    tasks = [synthetic_task(k) for k in range(n_tasks)]
    reps = orthogonal_task_representations(n_tasks, task_dim, seed=0)
    model = EntityForwardModel(task_dim=task_dim, hidden=32, hyper_hidden=32)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(1)
    pools = {k: [synthetic_batch(tasks[k], b, n, m, gen) for _ in range(8)] for k in range(n_tasks)}
    first = None
    for it in range(160):
        losses = train_explainer_step(model, optimiser, {k: pools[k][it % 8] for k in pools}, reps)
        first = first or losses
    assert set(losses) >= {"obs", "state", "reward", "total", "total/task_0"}
    assert losses["total"] < 0.5 * first["total"]  # the explainer learnt the dynamics

    snapshot = {name: p.detach().clone() for name, p in model.named_parameters()}
    for k in range(n_tasks):
        fresh = [synthetic_batch(tasks[k], b, n, m, torch.Generator().manual_seed(50 + k + 10 * i)) for i in range(4)]
        weights, z_new, history = fit_simplex_weights(model, reps, fresh, steps=60, lr=0.1, seed=k)
        assert weights.shape == (n_tasks,) and z_new.shape == (task_dim,) and len(history) == 60
        torch.testing.assert_close(weights.sum(), torch.tensor(1.0))
        torch.testing.assert_close(z_new, weights @ reps)
        assert int(weights.argmax()) == k and weights[k] > 0.5, (k, weights)
        assert history[-1] < history[0]
    for name, p in model.named_parameters():
        assert torch.equal(p, snapshot[name]), name  # explainer frozen
        assert p.requires_grad  # flags restored after the fit
