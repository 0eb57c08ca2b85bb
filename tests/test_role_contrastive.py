"""Role encoder, contrastive role loss (ACORM convention), momentum update and k-means."""

import math

import torch
from sklearn.metrics import adjusted_rand_score

from mcrr_core.nets import RoleEncoder, contrastive_role_loss, kmeans_labels


def hand_loss(q, k, labels, W, group=None):
    """L_role written out with math.exp: for each query i, positives = keys of the same group
    with the same label (its own key included, as in ACORM), denominator = all keys of its group."""
    group = group or [0] * len(q)
    total = 0.0
    for i in range(len(q)):

        def s(j, i=i):
            return sum(q[i][a] * W[a][b] * k[j][b] for a in range(len(W)) for b in range(len(W)))

        same_set = [j for j in range(len(q)) if group[j] == group[i]]
        num = sum(math.exp(s(j)) for j in same_set if labels[j] == labels[i])
        den = sum(math.exp(s(j)) for j in same_set)
        total += -math.log(num / den)
    return total / len(q)


def as_tensors(q, k, labels, W):
    return (
        torch.tensor(q, dtype=torch.float64),
        torch.tensor(k, dtype=torch.float64),
        torch.tensor(labels),
        torch.tensor(W, dtype=torch.float64),
    )


def test_role_loss_closed_form():
    # Two clusters of identical unit vectors, W = I: same-cluster logits 1, others 0, so every
    # query has loss -log(2e / (2e + 2)) = log(1 + 1/e).
    q = k = [[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]
    loss = contrastive_role_loss(*as_tensors(q, k, [0, 0, 1, 1], [[1.0, 0.0], [0.0, 1.0]]))
    assert math.isclose(loss.item(), math.log(1 + math.exp(-1)), rel_tol=1e-12)


def test_role_loss_matches_hand_computation():
    q = [[0.3, -1.2], [1.5, 0.4], [-0.7, 0.9], [0.2, 0.25]]
    k = [[0.5, 0.1], [-0.3, 1.1], [0.8, -0.6], [1.0, 0.7]]
    W = [[1.0, 0.5], [-0.25, 2.0]]  # not symmetric: catches q^T W^T k
    labels = [0, 1, 0, 0]  # query 1 is alone: only its own key is positive
    got = contrastive_role_loss(*as_tensors(q, k, labels, W)).item()
    assert math.isclose(got, hand_loss(q, k, labels, W), rel_tol=1e-10)
    # The example discriminates the convention: W transposed gives a different number.
    Wt = [[W[b][a] for b in range(2)] for a in range(2)]
    assert abs(hand_loss(q, k, labels, Wt) - got) > 1e-3

    # With groups (ACORM: one set per episode and timestep) the sums run inside each group only.
    group = [0, 0, 1, 1]
    got_g = contrastive_role_loss(*as_tensors(q, k, labels, W), group=torch.tensor(group)).item()
    assert math.isclose(got_g, hand_loss(q, k, labels, W, group), rel_tol=1e-10)
    assert abs(got_g - got) > 1e-3


def test_role_loss_stable_for_huge_logits_and_padding_groups():
    g = torch.Generator().manual_seed(0)
    q, k = torch.randn(7, 3, generator=g) * 1e3, torch.randn(7, 3, generator=g) * 1e3
    q.requires_grad_(True)
    W = torch.eye(3, requires_grad=True)
    labels = torch.tensor([0, 1, 0, 2, 1, 0, 0])
    group = torch.tensor([5, 5, 5, 9, 9, 2, 5])  # uneven group sizes -> padded packing
    loss = contrastive_role_loss(q, k, labels, W, group=group)
    loss.backward()
    assert torch.isfinite(loss) and loss >= 0
    assert torch.isfinite(q.grad).all() and torch.isfinite(W.grad).all()


def test_momentum_update_arithmetic_and_no_key_gradients():
    torch.manual_seed(0)
    enc = RoleEncoder(hidden=4, role_dim=2)
    for p_key, p_online in zip(enc.key_encoder.parameters(), enc.encoder.parameters()):
        assert torch.equal(p_key, p_online)  # starts as a copy
        assert not p_key.requires_grad
    with torch.no_grad():
        for p in enc.encoder.parameters():
            p.fill_(1.0)
        for p in enc.key_encoder.parameters():
            p.fill_(0.0)
    enc.momentum_update(tau=0.1)  # key = 0.1 * 1 + 0.9 * 0
    assert all(torch.allclose(p, torch.full_like(p, 0.1)) for p in enc.key_encoder.parameters())
    enc.momentum_update(tau=0.1)  # key = 0.1 * 1 + 0.9 * 0.1
    assert all(torch.allclose(p, torch.full_like(p, 0.19)) for p in enc.key_encoder.parameters())
    assert all(torch.equal(p, torch.ones_like(p)) for p in enc.encoder.parameters())

    # Gradients reach the online encoder and W, never the key encoder.
    e = torch.randn(6, 4)
    keys = enc.keys(e)
    assert not keys.requires_grad
    loss = contrastive_role_loss(enc(e), keys, torch.tensor([0, 0, 1, 1, 2, 2]), enc.W)
    loss.backward()
    assert all(p.grad is None for p in enc.key_encoder.parameters())
    assert enc.W.grad is not None and enc.encoder[0][0].weight.grad is not None
    assert all(p.requires_grad for p in enc.encoder.parameters())


def blobs(n_per, centres, spread, seed):
    g = torch.Generator().manual_seed(seed)
    c = torch.tensor(centres, dtype=torch.float32)
    truth = torch.arange(len(centres)).repeat_interleave(n_per)
    return c[truth] + spread * torch.randn(len(truth), c.shape[1], generator=g), truth


def test_kmeans_deterministic_under_seed():
    x = torch.randn(3000, 64, generator=torch.Generator().manual_seed(1))
    a, b = kmeans_labels(x, 3, seed=4), kmeans_labels(x, 3, seed=4)
    assert torch.equal(a, b) and a.dtype == torch.long and a.shape == (3000,)
    assert set(a.tolist()) == {0, 1, 2}
    state = torch.get_rng_state()
    kmeans_labels(x, 3, seed=5)
    assert torch.equal(state, torch.get_rng_state())  # global RNG untouched


def test_kmeans_recovers_separated_clusters_and_small_groups():
    x, truth = blobs(40, [[0, 0, 0], [10, 0, 0], [0, 10, 10]], 0.5, seed=2)
    perm = torch.randperm(len(x), generator=torch.Generator().manual_seed(3))
    x, truth = x[perm], truth[perm]
    assert adjusted_rand_score(truth, kmeans_labels(x, 3, seed=0)) == 1.0

    # Fewer points than clusters: each point its own cluster.
    two = torch.tensor([[0.0, 1.0], [5.0, 5.0]])
    labels = kmeans_labels(two, 3, seed=0)
    assert labels[0] != labels[1] and labels.min() >= 0 and labels.max() < 3

    # Groups are clustered independently. Group b's three tight blobs sit within 1 of group a's
    # third blob: clustering all points jointly with k = 3 would lump group b into one cluster.
    xa, ta = blobs(5, [[0, 0], [10, 0], [20, 0]], 0.05, seed=4)
    xb, tb = blobs(5, [[19, 0], [20, 1], [21, 0]], 0.05, seed=5)
    x = torch.cat([xa, xb])
    group = torch.tensor([7] * 15 + [1] * 15)
    labels = kmeans_labels(x, 3, seed=0, group=group)
    assert adjusted_rand_score(ta, labels[:15]) == 1.0
    assert adjusted_rand_score(tb, labels[15:]) == 1.0
    assert adjusted_rand_score(tb, kmeans_labels(x, 3, seed=0)[15:]) < 1.0  # the contrast
