"""The attention role-collaboration mixer is monotone, population- and permutation-invariant."""

import pytest
import torch

from mcrr_core.env import layout
from mcrr_core.nets.mixer import RoleMixer

ROLE_DIM = 8


def make_inputs(b, n, m, seed, dead_frac=0.3):
    g = torch.Generator().manual_seed(seed)
    ally_alive = torch.rand(b, n, generator=g) > dead_frac
    enemy_alive = torch.rand(b, m, generator=g) > dead_frac
    return dict(
        q_chosen=torch.randn(b, n, generator=g),
        state_env=torch.rand(b, layout.STATE_ENV_DIM, generator=g),
        state_ally=torch.randn(b, n, layout.STATE_ENTITY_DIM, generator=g),
        state_enemy=torch.randn(b, m, layout.STATE_ENTITY_DIM, generator=g),
        ally_alive=ally_alive,
        enemy_alive=enemy_alive,
        role=torch.randn(b, n, ROLE_DIM, generator=g),
    )


def make_mixer(use_role, heads=2, seed=0):
    torch.manual_seed(seed)
    return RoleMixer(role_dim=ROLE_DIM, embed=16, heads=heads, use_role=use_role, hypernet_hidden=16)


@pytest.mark.parametrize("use_role", [True, False])
@pytest.mark.parametrize("n,m", [(3, 3), (5, 6), (10, 12)])
def test_q_tot_is_monotone_in_every_agent_q(use_role, n, m):
    """dQ_tot/dQ_i >= 0 everywhere (QMIX's IGM condition), for any population size."""
    mixer = make_mixer(use_role)
    inp = make_inputs(16, n, m, seed=n * 100 + m)
    q = inp.pop("q_chosen").requires_grad_(True)
    q_tot, _ = mixer(q, **inp)
    assert q_tot.shape == (16,)
    (grad,) = torch.autograd.grad(q_tot.sum(), q)
    assert (grad >= 0).all()
    assert (grad[inp["ally_alive"]] > 0).any()  # alive agents really mix in
    assert (grad[~inp["ally_alive"]] == 0).all()  # dead agents' (no-op) Q does not


@pytest.mark.parametrize("use_role", [True, False])
def test_one_mixer_runs_on_different_populations_and_pads_invariantly(use_role):
    """The same weights mix 3m and 10m_vs_12m; padding with dead units changes nothing."""
    mixer = make_mixer(use_role)
    for n, m in [(3, 3), (10, 12)]:
        inp = make_inputs(4, n, m, seed=n)
        q_tot, attn = mixer(**inp)
        assert q_tot.shape == (4,) and attn.shape == (4, n, 1 + n + m)
        assert torch.isfinite(q_tot).all()

    inp = make_inputs(4, 3, 3, seed=7)
    q_tot, _ = mixer(**inp)
    pad = make_inputs(4, 2, 4, seed=8)  # 2 padded agents, 4 padded enemies, all dead
    padded = {
        "q_chosen": torch.cat([inp["q_chosen"], pad["q_chosen"]], 1),
        "state_env": inp["state_env"],
        "state_ally": torch.cat([inp["state_ally"], pad["state_ally"]], 1),
        "state_enemy": torch.cat([inp["state_enemy"], pad["state_enemy"]], 1),
        "ally_alive": torch.cat([inp["ally_alive"], torch.zeros(4, 2, dtype=torch.bool)], 1),
        "enemy_alive": torch.cat([inp["enemy_alive"], torch.zeros(4, 4, dtype=torch.bool)], 1),
        "role": torch.cat([inp["role"], pad["role"]], 1),
    }
    q_tot_padded, _ = mixer(**padded)
    torch.testing.assert_close(q_tot_padded, q_tot, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("use_role", [True, False])
def test_permuting_agents_or_enemies_leaves_q_tot_unchanged(use_role):
    mixer = make_mixer(use_role)
    n, m = 6, 7
    inp = make_inputs(8, n, m, seed=3)
    q_tot, attn = mixer(**inp)

    perm = torch.randperm(n, generator=torch.Generator().manual_seed(1))
    by_agent = dict(inp)
    for key in ("q_chosen", "state_ally", "ally_alive", "role"):
        by_agent[key] = inp[key][:, perm]
    q_perm, attn_perm = mixer(**by_agent)
    torch.testing.assert_close(q_perm, q_tot, rtol=1e-5, atol=1e-5)
    # Attention is equivariant: agent perm[i]'s row, with ally columns permuted the same way.
    cols = torch.cat([torch.zeros(1, dtype=torch.long), 1 + perm, 1 + n + torch.arange(m)])
    torch.testing.assert_close(attn_perm, attn[:, perm][:, :, cols], rtol=1e-5, atol=1e-6)

    perm_e = torch.randperm(m, generator=torch.Generator().manual_seed(2))
    by_enemy = dict(inp)
    for key in ("state_enemy", "enemy_alive"):
        by_enemy[key] = inp[key][:, perm_e]
    q_perm_e, _ = mixer(**by_enemy)
    torch.testing.assert_close(q_perm_e, q_tot, rtol=1e-5, atol=1e-5)


def test_attention_is_a_distribution_over_living_state_tokens():
    mixer = make_mixer(use_role=True, heads=2)
    n, m = 4, 5
    inp = make_inputs(32, n, m, seed=11, dead_frac=0.5)
    inp["ally_alive"][0] = False  # a row with every unit dead still has the env token
    inp["enemy_alive"][0] = False
    _, attn = mixer(**inp)
    torch.testing.assert_close(attn.sum(-1), torch.ones(32, n))
    dead = ~torch.cat([torch.ones(32, 1, dtype=torch.bool), inp["ally_alive"], inp["enemy_alive"]], 1)
    assert (attn.masked_select(dead.unsqueeze(1).expand_as(attn)) == 0).all()
    torch.testing.assert_close(attn[0, :, 0], torch.ones(n))


def test_role_changes_the_mix_only_when_used():
    """With use_role the role indexes the attention (the 'w/o Role' ablation ignores it)."""
    inp = make_inputs(8, 4, 4, seed=5)
    other_roles = dict(inp, role=torch.randn(8, 4, ROLE_DIM))
    with_role = make_mixer(use_role=True)
    assert not torch.allclose(with_role(**inp)[1], with_role(**other_roles)[1])
    without = make_mixer(use_role=False)
    torch.testing.assert_close(without(**inp)[0], without(**other_roles)[0])
    with pytest.raises(ValueError):
        with_role(**dict(inp, role=None))


def test_leading_time_dimension():
    mixer = make_mixer(use_role=True)
    inp = make_inputs(6, 3, 4, seed=9)
    q_tot, attn = mixer(**inp)
    as_bt = {k: v.reshape(2, 3, *v.shape[1:]) for k, v in inp.items()}
    q_bt, attn_bt = mixer(**as_bt)
    assert q_bt.shape == (2, 3) and attn_bt.shape == (2, 3, 3, 8)
    torch.testing.assert_close(q_bt.reshape(6), q_tot)
