"""AgentNet + QHead: population invariance, entity-order equivariance, masking, step == sequence.
The same properties are asserted of the updet variant's TransformerAgentNet."""

import pytest
import torch

from mcrr_core.env import layout
from mcrr_core.nets import UNAVAILABLE_Q, AgentNet, EntityAttention, QHead
from mcrr_core.nets.packed_entities import PackedEntities
from mcrr_core.nets.transformer_agent import TransformerAgentNet

H, HEADS, ROLE, TASK = 16, 4, 8, 8  # small widths keep the tests fast; nothing depends on them

# name: (agents N, enemies M, healer agent indices). S = M, or max(N, M) with healers (MMM2).
MAPS = {"3m": (3, 3, ()), "10m_vs_12m": (10, 12, ()), "2s3z": (5, 5, ()), "MMM2": (10, 12, (9,))}


def slot_entity_for(n, m, healers=()):
    """[N, S] like the env: attack slot j -> enemy j (entity N-1+j); a healer's slot j -> ally j
    in its own ally list (self skipped), -1 elsewhere."""
    s = max(n, m) if healers else m
    slots = torch.full((n, s), -1, dtype=torch.long)
    for i in range(n):
        if i in healers:
            for j in range(n):
                if j != i:
                    slots[i, j] = j if j < i else j - 1
        else:
            slots[i, :m] = torch.arange(m) + n - 1
    return slots


def random_inputs(b, t, n, m, seed=0):
    g = torch.Generator().manual_seed(seed)
    e = n - 1 + m
    own_in = torch.rand(b, t, n, layout.AGENT_OWN_INPUT_DIM, generator=g)
    mask = torch.rand(b, t, n, e, generator=g) < 0.6
    mask[0, 0, 0] = False  # one observer that sees nothing
    entities = torch.randn(b, t, n, e, layout.ENTITY_DIM, generator=g) * mask.unsqueeze(-1)
    return own_in, entities, mask


def dense(entity_embedding):
    """[..., E, H] of an agent network's entity embeddings (AgentNet's come packed)."""
    return entity_embedding.dense() if isinstance(entity_embedding, PackedEntities) else entity_embedding


AGENT_NETS = {"gru": AgentNet, "transformer": TransformerAgentNet}
every_agent_net = pytest.mark.parametrize("arch", list(AGENT_NETS))


def make_nets(use_role=True, use_task=True, seed=0, arch="gru"):
    torch.manual_seed(seed)
    return AGENT_NETS[arch](hidden=H, heads=HEADS), QHead(H, ROLE, TASK, use_role, use_task)


def run_q(agent, head, own_in, entities, mask, slots, seed=1):
    out = agent.forward_sequence(own_in, entities, mask)
    g = torch.Generator().manual_seed(seed)
    z = torch.rand(*out.embedding.shape[:-1], ROLE, generator=g)
    z_task = torch.rand(TASK, generator=g)
    return out, head(out.embedding, out.entity_embedding, slots, z=z, z_task=z_task), (z, z_task)


@every_agent_net
def test_population_invariance_one_instance_all_maps(arch):
    agent, head = make_nets(arch=arch)
    n_params = sum(p.numel() for p in agent.parameters()) + sum(p.numel() for p in head.parameters())
    b, t = 2, 3
    for name, (n, m, healers) in MAPS.items():
        own_in, entities, mask = random_inputs(b, t, n, m)
        slots = slot_entity_for(n, m, healers)
        out, q, _ = run_q(agent, head, own_in, entities, mask, slots)
        e = n - 1 + m
        assert out.embedding.shape == (b, t, n, H), name
        assert out.hidden.shape == (b, n, H), name
        assert out.entity_embedding.shape == (b, t, n, e, H), name
        assert out.attention.shape == (b, t, n, HEADS, e), name
        assert q.shape == (b, t, n, layout.N_BASIC_ACTIONS + slots.shape[1]), name
        assert torch.isfinite(q).all() and torch.isfinite(out.embedding).all(), name
        # Slots addressing no entity carry the "never available" value, the others do not.
        no_entity = (slots < 0).expand(b, t, n, -1)
        assert (q[..., layout.N_BASIC_ACTIONS :][no_entity] == UNAVAILABLE_Q).all(), name
        assert (q[..., layout.N_BASIC_ACTIONS :][~no_entity] > UNAVAILABLE_Q / 2).all(), name
        # Gradients stay finite even with an observer that sees no entity.
        agent.zero_grad()
        head.zero_grad()
        q.masked_fill(q <= UNAVAILABLE_Q / 2, 0.0).sum().backward()
        for p in list(agent.parameters()) + list(head.parameters()):
            assert p.grad is None or torch.isfinite(p.grad).all(), name
    assert n_params == sum(p.numel() for p in agent.parameters()) + sum(p.numel() for p in head.parameters())


@every_agent_net
def test_entity_order_equivariance(arch):
    agent, head = make_nets(arch=arch)
    n, m, healers = MAPS["MMM2"]
    e = n - 1 + m
    own_in, entities, mask = random_inputs(2, 4, n, m, seed=3)
    slots = slot_entity_for(n, m, healers)
    # A different permutation of the entity list for every agent (fixed over time, like the map).
    g = torch.Generator().manual_seed(7)
    perm = torch.stack([torch.randperm(e, generator=g) for _ in range(n)])  # [N, E]: new -> old
    inv = torch.argsort(perm, dim=-1)  # old -> new
    p_ent = torch.gather(entities, 3, perm[None, None, :, :, None].expand_as(entities))
    p_mask = torch.gather(mask, 3, perm[None, None].expand_as(mask))
    p_slots = torch.where(slots >= 0, torch.gather(inv, 1, slots.clamp_min(0)), slots)

    out, q, (z, z_task) = run_q(agent, head, own_in, entities, mask, slots)
    p_out = agent.forward_sequence(own_in, p_ent, p_mask)
    p_q = head(p_out.embedding, p_out.entity_embedding, p_slots, z=z, z_task=z_task)

    torch.testing.assert_close(p_out.embedding, out.embedding, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(p_q, q, atol=1e-5, rtol=1e-5)  # same action -> same entity -> same Q
    # Per-entity scores and attention weights move with the entities.
    qb, qe = head.q_parts(out.embedding, out.entity_embedding, z, z_task)
    p_qb, p_qe = head.q_parts(p_out.embedding, p_out.entity_embedding, z, z_task)
    torch.testing.assert_close(p_qb, qb, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(p_qe, torch.gather(qe, 3, perm[None, None].expand_as(qe)), atol=1e-5, rtol=1e-5)
    att_perm = perm[None, None, :, None, :].expand_as(out.attention)
    torch.testing.assert_close(p_out.attention, torch.gather(out.attention, 4, att_perm), atol=1e-6, rtol=1e-5)
    # Guard against a vacuous test: the permutation really changed the per-entity scores.
    assert not torch.allclose(p_qe, qe)


def test_attention_weights_masked_softmax():
    agent, _ = make_nets()
    own_in, entities, mask = random_inputs(2, 3, 5, 5, seed=5)
    w = agent.forward_sequence(own_in, entities, mask).attention  # [B, T, N, h, E]
    m = mask.unsqueeze(-2).expand_as(w)
    assert (w[~m] == 0).all()
    sums = w.sum(-1)
    seen = mask.any(-1).unsqueeze(-1).expand_as(sums)
    torch.testing.assert_close(sums[seen], torch.ones_like(sums[seen]))
    assert (sums[~seen] == 0).all() and (~seen).any()


def test_transformer_attention_reads_only_visible_entities():
    """The hidden token's weights on the entity tokens are 0 on invisible entities and leave the
    rest of the mass to the own and hidden tokens; the outputs do not depend on what an
    invisible entity's features say."""
    agent, _ = make_nets(arch="transformer")
    own_in, entities, mask = random_inputs(2, 3, 5, 5, seed=5)
    out = agent.forward_sequence(own_in, entities, mask)
    w = out.attention  # [B, T, N, h, E]
    assert (w[~mask.unsqueeze(-2).expand_as(w)] == 0).all()
    assert (w.sum(-1) < 1).all() and (w.sum(-1) >= 0).all()
    noise = torch.randn_like(entities) * (~mask).unsqueeze(-1)  # only invisible ones
    other = agent.forward_sequence(own_in, entities + noise, mask)
    torch.testing.assert_close(other.embedding, out.embedding)


def test_entity_attention_all_masked_rows_are_zero():
    torch.manual_seed(0)
    att = EntityAttention(query_dim=6, key_dim=5, embed_dim=8, heads=2, out_dim=7)
    query, keys = torch.randn(3, 4, 6, requires_grad=True), torch.randn(3, 4, 9, 5)
    mask = torch.rand(3, 4, 9) < 0.5
    mask[1, 2] = False
    mask[0, 0] = True
    out, w = att(query, keys, mask)
    assert out.shape == (3, 4, 7) and w.shape == (3, 4, 2, 9)
    assert (out[1, 2] == 0).all() and (w[1, 2] == 0).all()
    assert not (out[0, 0] == 0).all()
    out.sum().backward()
    assert torch.isfinite(query.grad).all()
    # Equal to a plain per-head softmax restricted to the valid keys.
    h, dh = 2, 4
    q = att.q_proj(query[0, 0]).view(h, dh)
    k = att.kv_proj(keys[0, 0])[:, : h * dh].view(9, h, dh)
    ref = torch.softmax(torch.einsum("hd,khd->hk", q, k) / dh**0.5, dim=-1)
    torch.testing.assert_close(w[0, 0], ref)


@every_agent_net
@pytest.mark.parametrize("with_h0", [False, True])
def test_forward_sequence_equals_repeated_step(with_h0, arch):
    agent, _ = make_nets(arch=arch)
    b, t, n, m = 2, 6, 4, 3
    own_in, entities, mask = random_inputs(b, t, n, m, seed=11)
    h0 = torch.randn(b, n, H) if with_h0 else None
    seq = agent.forward_sequence(own_in, entities, mask, h0)
    h = h0
    for step_t in range(t):
        out = agent.step(own_in[:, step_t], entities[:, step_t], mask[:, step_t], h)
        h = out.hidden
        torch.testing.assert_close(out.embedding, seq.embedding[:, step_t], atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(out.attention, seq.attention[:, step_t], atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(dense(out.entity_embedding), dense(seq.entity_embedding)[:, step_t])
    torch.testing.assert_close(h, seq.hidden, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(seq.hidden, seq.embedding[:, -1])
    # The recurrence matters (a wrong time/agent reshape would still give finite numbers).
    assert not torch.allclose(seq.embedding[:, 1], agent.step(own_in[:, 1], entities[:, 1], mask[:, 1], None).embedding)


def test_q_head_variant_flags():
    e, ent = torch.randn(2, 3, H), torch.randn(2, 3, 4, H)
    slots = slot_entity_for(3, 2)
    z, z_task = torch.randn(2, 3, ROLE), torch.randn(TASK)
    for use_role, use_task in [(True, True), (False, True), (False, False)]:
        head = QHead(H, ROLE, TASK, use_role, use_task)
        kwargs = {"z": z if use_role else None, "z_task": z_task if use_task else None}
        assert head(e, ent, slots, **kwargs).shape == (2, 3, layout.N_BASIC_ACTIONS + 2)
    with pytest.raises(ValueError):
        QHead(H, ROLE, TASK, use_role=False, use_task=False)(e, ent, slots, z=z)
    with pytest.raises(ValueError):
        QHead(H, ROLE, TASK, use_role=True, use_task=False)(e, ent, slots)
