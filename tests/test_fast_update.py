"""The learner's fast path is the same update: on a fixed batch its TD loss, Q_tot, agent
embeddings and every parameter's gradient equal those of the dense formulation (entity MLP,
attention and Q head over all E entity slots of every row, written out below as the reference)
within float noise. And the packed pieces equal their dense counterparts on random inputs,
empty observers and visible all-zero entities included."""

import copy

import numpy as np
import pytest
import torch

from mcrr_core.env import layout
from mcrr_core.learn.config import config_from_dict
from mcrr_core.learn.learner import Learner
from mcrr_core.learn.model import MCRRModel
from mcrr_core.learn.trainer import TaskSlot
from mcrr_core.nets import AgentNetOutput, EntityAttention, QHead, mlp
from mcrr_core.nets.packed_entities import encode_entities


def dense_forward_sequence(agent):
    """AgentNet.forward_sequence over all E slots (the reference: no packing)."""

    def forward(own_in, entities, mask, h0=None):
        b, t, n = own_in.shape[:3]
        own = agent.own_mlp(own_in)  # [B, T, N, H]
        ent = agent.entity_mlp(entities)  # [B, T, N, E, H]
        rel, weights = agent.attention(own, ent, mask)
        x = torch.cat([own, rel], dim=-1).permute(0, 2, 1, 3).reshape(b * n, t, 2 * agent.hidden)
        h = None if h0 is None else h0.reshape(1, b * n, agent.hidden)
        seq, h_last = agent.gru(x, h)
        emb = seq.reshape(b, n, t, agent.hidden).permute(0, 2, 1, 3)
        return AgentNetOutput(
            embedding=emb, hidden=h_last.reshape(b, n, agent.hidden), entity_embedding=ent, attention=weights
        )

    return forward


def m_config(variant):
    return config_from_dict(
        {
            "run": {
                "name": "fast",
                "variant": variant,
                "series": "M",
                "source_tasks": ["5m_vs_6m", "3m"],
                "seed": 5,
                "threads": 1,
            },
            "model": {"hidden": 16, "heads": 4, "role_dim": 8, "task_dim": 4, "mixer_embed": 8},
            "train": {
                "envs_per_task": 8,
                "batch_episodes": 8,
                "buffer_episodes": 64,
                "td_lambda": 0.6,
                "time_out_terminal": True,
            },
            "env": {"unit_separation": True},
        }
    )


def gradient_of(learner, chunks, slot_entity, z_task):
    stats, embeddings = learner.td_gradient(chunks, slot_entity, z_task)
    grads = {name: p.grad.clone() for name, p in learner.model.named_parameters() if p.grad is not None}
    return stats, [e for e, _, _ in embeddings], grads


@pytest.mark.parametrize("variant", ["mcrr", "refil"])  # refil: the imagined passes too
def test_packed_update_equals_the_dense_update_on_a_fixed_batch(variant):
    cfg = m_config(variant)
    torch.manual_seed(0)
    model = MCRRModel(cfg.model, cfg.flags)
    learner = Learner(model, cfg.train, seed=5, n_tasks=2)
    for p in learner.target.parameters():  # a target that differs from the online net
        p.add_(0.05 * torch.randn_like(p))
    slot = TaskSlot(0, "5m_vs_6m", cfg)
    z_task = torch.eye(4)[0] if cfg.flags.task_rep else None
    slot.collector.collect(model, z_task, 0.5, 8, slot.buffer)
    idx = np.arange(8)
    chunks = slot.buffer.batches(idx, max_chunks=3, overhead=0)
    visible = float(np.mean([c.obs["obs_entity_mask"].float().mean() for c in chunks]))
    assert 0.05 < visible < 0.9  # empty slots to skip, and seen ones

    fast = gradient_of(learner, chunks, slot.slot_entity, z_task)
    model.agent.forward_sequence = dense_forward_sequence(model.agent)
    learner.target.agent.forward_sequence = dense_forward_sequence(learner.target.agent)
    dense = gradient_of(learner, chunks, slot.slot_entity, z_task)

    assert fast[0]["td_loss"] == pytest.approx(dense[0]["td_loss"], rel=1e-5)
    assert fast[0]["q_tot"] == pytest.approx(dense[0]["q_tot"], rel=1e-5, abs=1e-6)
    for a, b in zip(fast[1], dense[1]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert fast[2].keys() == dense[2].keys() and len(fast[2]) > 10
    for name in dense[2]:
        torch.testing.assert_close(fast[2][name], dense[2][name], rtol=1e-4, atol=1e-6, msg=name)


def random_entities(seed=0, rows=(3, 5, 4), n_slots=7):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(*rows, n_slots, generator=g) < 0.4
    present = mask | (torch.rand(*rows, n_slots, generator=g) < 0.2)  # seen, or out of sight but targetable
    entities = torch.randn(*rows, n_slots, layout.ENTITY_DIM, generator=g) * present.unsqueeze(-1)
    mask[0, 0, 0] = False  # an observer that sees nothing
    entities[0, 0, 0] = 0.0
    mask[1, 2, 3, 4] = True  # a visible entity with all-zero features
    entities[1, 2, 3, 4] = 0.0
    return entities, mask


def test_packed_entities_attention_and_q_head_equal_the_dense_ones():
    torch.manual_seed(1)
    H = 16
    entity_mlp = mlp(layout.ENTITY_DIM, H, H, out_activation=True)
    attention = EntityAttention(H, H, H, heads=4, out_dim=H)
    head = QHead(H, 8, 4, use_role=False, use_task=False)
    entities, mask = random_entities()
    packed = encode_entities(entity_mlp, entities, mask)
    dense = entity_mlp(entities)
    assert packed.values.shape[0] < mask.numel()  # empty slots were skipped
    assert packed.shape == dense.shape
    torch.testing.assert_close(packed.dense(), dense)
    query = torch.randn(*mask.shape[:-1], H)
    out_p, w_p = attention.forward_packed(query, packed, mask)
    out_d, w_d = attention(query, dense, mask)
    torch.testing.assert_close(out_p, out_d, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(w_p, w_d, rtol=1e-5, atol=1e-6)
    assert torch.all(out_p[0, 0, 0] == 0) and torch.all(w_p[0, 0, 0] == 0)  # no key: zeros
    assert torch.all(w_p[1, 2, 3, :, 4] > 0)  # the visible zero row counts
    e = torch.randn(*mask.shape[:-1], H)
    for q_p, q_d in zip(head.q_parts(e, packed), head.q_parts(e, dense)):
        torch.testing.assert_close(q_p, q_d, rtol=1e-5, atol=1e-5)


def test_compiled_segment_attention_equals_the_torch_softmax_and_its_gradients():
    """EntityAttention.forward_packed on CPU float32 runs the compiled per-row loops of
    segment_attention.py; in float64 it runs the torch formulation. Same outputs, attention
    weights and gradients (of the query, the keys and every weight), with a gradient through
    the weights too, rows without a key and present-but-masked keys included."""
    torch.manual_seed(2)
    H = 16
    attention = EntityAttention(H, H, H, heads=4, out_dim=H)
    entities, mask = random_entities(seed=3, rows=(6, 5, 4), n_slots=9)
    entity_mlp = mlp(layout.ENTITY_DIM, H, H, out_activation=True)
    packed = encode_entities(entity_mlp, entities, mask)
    assert (~mask.reshape(-1)[packed.index]).any()  # present keys that are not visible
    values = packed.values.detach().requires_grad_()
    query = torch.randn(*mask.shape[:-1], H, requires_grad=True)
    weight_grad = torch.randn(*mask.shape[:-1], 4, mask.shape[-1])

    def grads(att, q, v):
        keys = type(packed)(v, packed.fill.to(v.dtype), packed.index, packed.row, packed.slots)
        out, w = att.forward_packed(q, keys, mask)
        (out.sin().sum() + (w * weight_grad.to(w.dtype)).sum()).backward()
        return out, w, [q.grad, v.grad] + [p.grad for p in att.parameters()]

    fast = grads(attention, query, values)
    reference = copy.deepcopy(attention).double()
    slow = grads(reference, query.detach().double().requires_grad_(), values.detach().double().requires_grad_())
    torch.testing.assert_close(fast[0].double(), slow[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(fast[1].double(), slow[1], rtol=1e-5, atol=1e-6)
    assert torch.all(fast[0][0, 0, 0] == 0) and torch.all(fast[1][0, 0, 0] == 0)  # no key: zeros
    for a, b in zip(fast[2], slow[2]):
        torch.testing.assert_close(a.double(), b, rtol=1e-4, atol=1e-5)
