"""Contrastive role representations (spec "Networks" 2 and "Losses"; ACORM, Hu et al. 2024).

    z_i^t  = f_theta(e_i^t)        online role encoder (trained: contrastive loss, and the TD loss
                                   through the Q input / mixer query)
    z'_i^t = f_theta'(e_i^t)       momentum (EMA) key encoder, never trained by gradient
    L_role = -log( sum_{p in pos(i)} exp(z_i^T W z'_p) / sum_{j in set(i)} exp(z_i^T W z'_j) )

Choices taken from ACORM's public code (NJU-RL/ACORM, ``ACORM_MAPPO/algorithm/acorm.py``
``update_recl``/``soft_update_params`` and the ACORM-QMIX ``RECL_NET``), where the MCRR paper is
silent:

* **Which agents form a set**: ACORM runs k-means and the InfoNCE sum separately for each
  (episode, timestep) of the sampled batch, over that timestep's N agents: the logits are a
  per-episode [N, N] matrix at each t and the loss sums over all (episode, t, anchor). Pass
  ``group = episode * T + t`` to reproduce this; ``group=None`` puts all rows in one set.
* **Self-positive**: yes. ACORM's positives are every agent with the anchor's cluster label,
  the anchor itself included, so the anchor's own momentum key z'_i is in the numerator (and in
  the denominator, which runs over all keys of the set). Hence the loss is always finite, even
  for an anchor alone in its cluster.
* **Logits**: raw bilinear q^T W k, no temperature, no normalisation of z; ACORM subtracts the
  row max before exp, we use logsumexp (same value, stable). W is initialised like ACORM's
  ``torch.rand(d, d)`` (uniform [0, 1)).
* **Averaging**: ACORM divides the summed loss by batch * T * N (padded slots count as zero);
  we take the mean over the queries actually passed (the caller drops padding / dead agents).
* **Gradient**: ACORM computes the agent embeddings e under ``no_grad`` for this loss, so the
  contrastive loss trains the role encoder and W only (caller: pass ``e.detach()``).
* **Momentum convention**: ACORM's ``soft_update``: ``key = tau * online + (1 - tau) * key``
  with a small ``tau`` (``role_tau`` = 0.005), so ``tau`` is the fraction of the online weights
  copied per update (not MoCo's m = 0.999 which weighs the key). ACORM calls it right after each
  contrastive update (and its MAPPO version again after every policy update).
* **How often**: the contrastive update (with fresh k-means labels) runs every
  ``train_recl_freq`` = 200 training iterations (the spec's T_d), K = ``cluster_num`` = 3; inside
  it k-means is re-run at every timestep (``multi_steps`` = 1) on the *agent embeddings* e, not
  on z. ACORM uses sklearn ``KMeans`` per (episode, t); ``kmeans_labels`` below does the same
  clustering for all groups at once in torch (k-means++ init + Lloyd, best of ``n_init``).
* **Encoder shape**: ACORM's role encoder is Linear + sigmoid; the spec asks for an MLP, so we
  use a two-layer MLP followed by ACORM's sigmoid (bounded z keeps the bilinear logits tame).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from mcrr_core.nets.agent_net import mlp

# ACORM's role_tau: fraction of the online weights copied into the key encoder per update.
DEFAULT_MOMENTUM_TAU = 0.005


class RoleEncoder(nn.Module):
    """Online role encoder e -> z, its momentum copy ``key_encoder`` and the similarity W.

    Args:
        hidden: width H of the agent embedding e.
        role_dim: width of z (spec default 32).
    """

    def __init__(self, hidden: int = 64, role_dim: int = 32):
        super().__init__()
        self.role_dim = role_dim
        self.encoder = nn.Sequential(mlp(hidden, hidden, role_dim), nn.Sigmoid())
        self.key_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.W = nn.Parameter(torch.rand(role_dim, role_dim))  # ACORM's initialisation

    def forward(self, e: torch.Tensor) -> torch.Tensor:
        """Online role representation: e [..., H] -> z [..., role_dim]."""
        return self.encoder(e)

    @torch.no_grad()
    def keys(self, e: torch.Tensor) -> torch.Tensor:
        """Momentum-encoder keys (no graph): e [..., H] -> z' [..., role_dim]."""
        return self.key_encoder(e)

    @torch.no_grad()
    def momentum_update(self, tau: float = DEFAULT_MOMENTUM_TAU) -> None:
        """ACORM's soft update: key <- tau * online + (1 - tau) * key (tau=1 copies)."""
        for key_p, online_p in zip(self.key_encoder.parameters(), self.encoder.parameters()):
            key_p.mul_(1.0 - tau).add_(online_p, alpha=tau)


def _pack_groups(group: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Lay the rows of each group side by side so each group is handled as one padded batch.

    Args:
        group: [M] integer group id per row (any values).
    Returns:
        index [G, P] long: row index of the p-th member of group g (0 where padding);
        valid [G, P] bool: True for real members. Members fill a prefix of each row, in their
        original order; G = number of distinct ids, P = largest group size.
    """
    _, inverse, counts = torch.unique(group, return_inverse=True, return_counts=True)
    order = torch.argsort(inverse, stable=True)  # rows sorted by group
    sorted_gid = inverse[order]
    starts = torch.cumsum(counts, 0) - counts  # first sorted slot per group
    position = torch.arange(group.numel(), device=group.device) - starts[sorted_gid]
    n_groups, width = counts.numel(), int(counts.max())
    index = torch.zeros(n_groups, width, dtype=torch.long, device=group.device)
    valid = torch.zeros(n_groups, width, dtype=torch.bool, device=group.device)
    index[sorted_gid, position] = order
    valid[sorted_gid, position] = True
    return index, valid


def _group_or_all(group: torch.Tensor | None, m: int, device: torch.device) -> torch.Tensor:
    return torch.zeros(m, dtype=torch.long, device=device) if group is None else group


def contrastive_role_loss(
    query: torch.Tensor, keys: torch.Tensor, labels: torch.Tensor, W: torch.Tensor, group: torch.Tensor | None = None
) -> torch.Tensor:
    """InfoNCE role loss with cluster-label positives (ACORM's convention, see module doc).

    Args:
        query:  [M, d] online role representations z_i (carry gradient).
        keys:   [M, d] momentum-encoder keys z'_i of the same rows (no gradient expected).
        labels: [M] cluster label of each row (k-means on the agent embeddings).
        W:      [d, d] learnable similarity matrix; logit(i, j) = query_i^T W keys_j.
        group:  [M] optional set id (e.g. episode * T + t): query i is contrasted only against
                keys with the same group id; None = one set of all M rows.
    Returns:
        scalar: mean over the M queries of
        -log( sum_{j: same group, same label} exp(l_ij) / sum_{j: same group} exp(l_ij) ),
        where the query's own key (j = i) counts as a positive.
    """
    if query.shape[0] == 0:
        return query.sum() * 0.0
    index, valid = _pack_groups(_group_or_all(group, query.shape[0], query.device))
    q, k, lab = query[index], keys[index], labels[index]  # [G, P, d], [G, P, d], [G, P]
    logits = torch.einsum("gpa,ab,gqb->gpq", q, W, k)  # [G, P(query), P(key)]
    key_valid = valid.unsqueeze(1)  # [G, 1, P]
    positive = (lab.unsqueeze(2) == lab.unsqueeze(1)) & key_valid
    # Finite fill (not -inf) keeps padded query rows NaN-free in the backward pass; real rows
    # always contain their own key, so exp(fill - logsumexp) is exactly 0 there.
    fill = torch.finfo(logits.dtype).min
    log_all = torch.logsumexp(logits.masked_fill(~key_valid, fill), dim=-1)  # [G, P]
    log_pos = torch.logsumexp(logits.masked_fill(~positive, fill), dim=-1)  # [G, P]
    return (log_all - log_pos)[valid].mean()


def _sq_dist(x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Squared distances x [G, P, d], c [G, K, d] -> [G, P, K]."""
    d2 = (x * x).sum(-1, keepdim=True) - 2.0 * x @ c.transpose(1, 2) + (c * c).sum(-1).unsqueeze(1)
    return d2.clamp_min_(0.0)


def _kmeanspp_init(
    x: torch.Tensor, valid: torch.Tensor, counts: torch.Tensor, k: int, gen: torch.Generator
) -> torch.Tensor:
    """k-means++ seeding per group: x [G, P, d], valid [G, P] (prefix), counts [G] -> [G, k, d].
    Centres j >= counts[g] (group smaller than k) are placeholders, ignored by the caller."""
    n_groups = x.shape[0]
    rows = torch.arange(n_groups, device=x.device)
    first = (torch.rand(n_groups, generator=gen) * counts.cpu()).long()  # uniform valid member
    centres = [x[rows, first.to(x.device)]]  # [G, d]
    d2 = _sq_dist(x, centres[0].unsqueeze(1)).squeeze(-1) * valid  # [G, P]
    for _ in range(1, k):
        weight = d2.cpu().double()
        # Groups whose remaining points all coincide with chosen centres: sample uniformly.
        degenerate = weight.sum(-1) <= 0
        weight[degenerate] = valid.cpu()[degenerate].double()
        pick = torch.multinomial(weight, 1, generator=gen).squeeze(-1).to(x.device)
        centres.append(x[rows, pick])
        d2 = torch.minimum(d2, _sq_dist(x, centres[-1].unsqueeze(1)).squeeze(-1) * valid)
    return torch.stack(centres, dim=1)


def _lloyd(
    x: torch.Tensor, valid: torch.Tensor, centres: torch.Tensor, centre_ok: torch.Tensor, max_iter: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lloyd iterations; returns labels [G, P] and inertia [G]. Empty clusters keep their centre."""
    k = centres.shape[1]
    labels = None
    for _ in range(max_iter + 1):
        d2 = _sq_dist(x, centres).masked_fill(~centre_ok.unsqueeze(1), float("inf"))  # [G, P, K]
        new_labels = d2.argmin(-1)  # [G, P]
        if labels is not None and torch.equal(new_labels[valid], labels[valid]):
            break
        labels = new_labels
        onehot = F.one_hot(labels, k).to(x.dtype) * valid.unsqueeze(-1)  # [G, P, K]
        size = onehot.sum(1)  # [G, K]
        means = onehot.transpose(1, 2) @ x / size.clamp_min(1.0).unsqueeze(-1)  # [G, K, d]
        centres = torch.where((size > 0).unsqueeze(-1), means, centres)
    inertia = (d2.min(-1).values * valid).sum(-1)  # [G]
    return new_labels, inertia


@torch.no_grad()
def kmeans_labels(
    points: torch.Tensor, k: int, seed: int = 0, group: torch.Tensor | None = None, n_init: int = 3, max_iter: int = 50
) -> torch.Tensor:
    """k-means cluster labels, computed independently inside each group, deterministic in seed.

    Args:
        points: [M, d] (e.g. detached agent embeddings e of the sampled batch).
        k: number of clusters K. A group with fewer than k members gets at most that many
           clusters (every member its own cluster when the points are distinct).
        seed: seeds the k-means++ initialisations (a private torch.Generator; global RNG untouched).
        group: [M] optional set id; None clusters all M points together. ACORM clusters each
               (episode, timestep) separately: group = episode * T + t.
        n_init: number of k-means++ restarts; the lowest within-group inertia wins (per group).
        max_iter: Lloyd iterations per restart (stops early when labels no longer change).
    Returns:
        labels [M] int64 in [0, k), on points.device. Label ids are arbitrary per group.
    """
    m = points.shape[0]
    if m == 0:
        return torch.zeros(0, dtype=torch.long, device=points.device)
    index, valid = _pack_groups(_group_or_all(group, m, points.device))
    x = points.detach().float()[index] * valid.unsqueeze(-1)  # [G, P, d]
    counts = valid.sum(-1)  # [G]
    centre_ok = torch.arange(k, device=x.device).unsqueeze(0) < counts.unsqueeze(1)  # [G, K]
    gen = torch.Generator().manual_seed(seed)

    best_labels, best_inertia = None, None
    for _ in range(n_init):
        centres = _kmeanspp_init(x, valid, counts, k, gen)
        labels, inertia = _lloyd(x, valid, centres, centre_ok, max_iter)
        if best_labels is None:
            best_labels, best_inertia = labels, inertia
        else:
            better = inertia < best_inertia  # strict: ties keep first
            best_labels = torch.where(better.unsqueeze(1), labels, best_labels)
            best_inertia = torch.minimum(inertia, best_inertia)

    out = torch.empty(m, dtype=torch.long, device=points.device)
    out[index[valid]] = best_labels[valid]
    return out
