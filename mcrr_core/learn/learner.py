"""One learning update: QMIX TD loss on a task's batch, and every T_d updates the contrastive
role loss (k-means on the agent embeddings) followed by the momentum-encoder update."""

from __future__ import annotations

import copy

import torch

from ..nets import contrastive_role_loss, kmeans_labels
from .config import TrainSection
from .device import module_device
from .episode_buffer import EpisodeBatch
from .imagined import imagined_q_tot, sample_unit_groups
from .model import MCRRModel, chosen_q
from .td_loss import double_q_next, masked_td_error_sum, td_lambda_targets, time_outs_as_terminal


def _slice_time(obs: dict[str, torch.Tensor], start: int, stop: int | None) -> dict[str, torch.Tensor]:
    return {k: v[:, start:stop] for k, v in obs.items()}


class Learner:
    def __init__(self, model: MCRRModel, cfg: TrainSection, seed: int = 0, n_tasks: int = 1):
        self.model = model
        self.cfg = cfg
        self.target = copy.deepcopy(model)
        self.target.requires_grad_(False)
        role_params = set()
        if model.role is not None:
            role_params = {id(p) for p in model.role.parameters()}
        main = [p for p in model.parameters() if p.requires_grad and id(p) not in role_params]
        # the role encoder's own parameters are also trained by the TD loss through Q and mixer
        td_params = main + ([p for p in model.role.encoder.parameters()] if model.role is not None else [])
        # one Adam over the TD parameters, or one per source task (train.task_gradients =
        # "own_adam"): the parameters are shared either way, only the moments are the task's
        self.optimizers = [
            torch.optim.Adam(td_params, lr=cfg.lr) for _ in range(n_tasks if cfg.task_gradients == "own_adam" else 1)
        ]
        self.td_params = td_params
        # "balanced": running mean of each task's squared TD gradient norm (before clipping),
        # as an exponential average with its update count (for the bias correction)
        self.task_grad_sq = [0.0] * n_tasks
        self.task_grad_updates = [0] * n_tasks
        self.role_optimizer = None
        if model.role is not None:
            self.role_params = [p for p in model.role.parameters() if p.requires_grad]
            self.role_optimizer = torch.optim.Adam(self.role_params, lr=cfg.lr)
        self.updates = 0
        self.seed = seed
        # TD updates between target copies: one update per episodes_per_iteration episodes
        self.target_interval = max(1, cfg.target_update_episodes // cfg.episodes_per_iteration)

    def optimizer_of(self, task: int) -> torch.optim.Adam:
        """The Adam that steps TD updates on source task ``task`` (index in run.source_tasks)."""
        return self.optimizers[task if len(self.optimizers) > 1 else 0]

    def update(
        self,
        batches: EpisodeBatch | list[EpisodeBatch],
        slot_entity: torch.Tensor,
        z_task: torch.Tensor | None,
        task: int = 0,
    ) -> dict:
        """One TD update on one task's sample (+ contrastive every role_interval updates).

        ``batches`` is one batch or the chunks of one sample (``EpisodeBuffer.batches``): the
        loss is the masked mean over all their real steps, so chunking changes only the padded
        work, not the loss or its gradient (episodes are independent, and padding after an
        episode's end never reaches its earlier steps through the causal GRU)."""
        cfg = self.cfg
        stats, embeddings = self.td_gradient(batches, slot_entity, z_task)
        if cfg.task_gradients == "balanced":
            stats["grad_scale"] = self.balance_task_gradient(task)
        grad_norm = torch.nn.utils.clip_grad_norm_(self.td_params, cfg.grad_clip)
        self.optimizer_of(task).step()
        self.updates += 1
        stats["grad_norm"] = float(grad_norm)
        if self.role_optimizer is not None and self.updates % cfg.role_interval == 0:
            stats["role_loss"] = self.contrastive_update(embeddings)
        if self.updates % self.target_interval == 0:
            self.target.load_state_dict(self.model.state_dict())
        return stats

    def balance_task_gradient(self, task: int, beta: float = 0.99) -> float:
        """train.task_gradients = "balanced": scale the TD gradient in .grad of an update on
        ``task`` by sqrt(mean over tasks of n_k) / sqrt(n_task), where n_k is task k's running
        mean squared gradient norm (this update's included; tasks not yet updated left out).
        So every task's steps have the same typical size under the one shared Adam, whose
        momentum still averages the tasks' directions. Returns the scale (1 for one task)."""
        norm_sq = float(sum((p.grad.detach() ** 2).sum() for p in self.td_params if p.grad is not None))
        self.task_grad_sq[task] = beta * self.task_grad_sq[task] + (1 - beta) * norm_sq
        self.task_grad_updates[task] += 1
        scale = self.balance_scale(task, beta)
        self.scale_td_gradients(scale)
        return scale

    def scale_td_gradients(self, scale: float) -> None:
        for p in self.td_params:
            if p.grad is not None:
                p.grad.mul_(scale)

    def balance_scale(self, task: int, beta: float = 0.99) -> float:
        """The "balanced" scale of ``task``'s gradients from the running norms as they stand."""
        running = [sq / (1 - beta**n) for sq, n in zip(self.task_grad_sq, self.task_grad_updates) if n > 0]
        if self.task_grad_updates[task] == 0:
            return 1.0
        own = self.task_grad_sq[task] / (1 - beta ** self.task_grad_updates[task])
        return (sum(running) / len(running) / max(own, 1e-30)) ** 0.5

    def balance_state(self) -> dict:
        return {"task_grad_sq": list(self.task_grad_sq), "task_grad_updates": list(self.task_grad_updates)}

    def load_balance_state(self, state: dict) -> None:
        self.task_grad_sq = [float(v) for v in state["task_grad_sq"]]
        self.task_grad_updates = [int(v) for v in state["task_grad_updates"]]

    def td_gradient(
        self, batches: EpisodeBatch | list[EpisodeBatch], slot_entity: torch.Tensor, z_task: torch.Tensor | None
    ) -> tuple[dict, list]:
        """The TD loss's gradient on one sample, left in the parameters' .grad (unclipped; no
        step). Returns ({"td_loss", "q_tot"}: means over the sample's real steps, and the
        (embedding, obs, filled) of each chunk for the contrastive update)."""
        device = module_device(self.model)  # each sampled chunk moves there once
        chunks = [b.to(device) for b in ([batches] if isinstance(batches, EpisodeBatch) else batches)]
        slot_entity = slot_entity.to(device)
        z_task = None if z_task is None else z_task.to(device)
        denominator = max(sum(float(b.filled.sum()) for b in chunks), 1.0)
        for p in self.td_params:
            p.grad = None
        td_total = q_tot_total = 0.0
        embeddings = []
        # refil's random groups: drawn from (seed, update) so a resumed run draws the same ones
        groups = (
            torch.Generator().manual_seed(self.seed * 1_000_003 + self.updates)
            if self.model.flags.imagined_groups
            else None
        )
        for batch in chunks:
            td_sum, q_tot_sum, embedding = self._td_chunk(batch, slot_entity, z_task, groups)
            (td_sum / denominator).backward()
            td_total += float(td_sum.detach())
            q_tot_total += q_tot_sum
            embeddings.append((embedding, batch.obs, batch.filled))
        return {"td_loss": td_total / denominator, "q_tot": q_tot_total / denominator}, embeddings

    def _td_chunk(
        self,
        batch: EpisodeBatch,
        slot_entity: torch.Tensor,
        z_task: torch.Tensor | None,
        groups: torch.Generator | None,
    ) -> tuple[torch.Tensor, float, torch.Tensor]:
        """Sum of squared TD errors over the chunk's real steps (with its graph), the sum of
        its Q_tot, and the agent embeddings [B, T+1, N, H] (detached) for the role update.
        Variant refil: the sum is (1 - w) TD + w imagined TD (``imagined.py``)."""
        model, cfg = self.model, self.cfg
        obs = batch.obs  # [B, T+1, ...]
        online = model.agent_sequence(obs, slot_entity, z_task)
        q_chosen = chosen_q(online.q[:, :-1], batch.actions)  # [B,T,N]
        q_tot, _ = model.mix(q_chosen, _slice_time(obs, 0, -1), None if online.role is None else online.role[:, :-1])
        y = self.td_targets(batch, online.q, slot_entity, z_task)
        td_sum = masked_td_error_sum(q_tot, y, batch.filled)
        if model.flags.imagined_groups:
            n_units = obs["ally_alive"].shape[-1] + obs["enemy_alive"].shape[-1]
            unit_group = sample_unit_groups(batch.actions.shape[0], n_units, groups).to(batch.actions.device)
            q_imagined = imagined_q_tot(model, obs, batch.actions, slot_entity, z_task, unit_group)
            w = cfg.imagined_weight
            td_sum = (1 - w) * td_sum + w * masked_td_error_sum(q_imagined, y, batch.filled)
        q_tot_sum = float((q_tot.detach() * batch.filled).sum())
        return td_sum, q_tot_sum, online.embedding.detach()

    @torch.no_grad()
    def td_targets(
        self, batch: EpisodeBatch, online_q: torch.Tensor, slot_entity: torch.Tensor, z_task: torch.Tensor | None
    ) -> torch.Tensor:
        """TD targets y [B, T]: double Q (argmax of the online Q [B, T+1, N, A] at t+1, valued
        by the target networks), the target mixer, one-step or TD(lambda) returns."""
        obs = batch.obs
        target = self.target.agent_sequence(obs, slot_entity, z_task)
        q_next = double_q_next(online_q[:, 1:].detach(), target.q[:, 1:], obs["avail_actions"][:, 1:])
        q_tot_next, _ = self.target.mix(
            q_next, _slice_time(obs, 1, None), None if target.role is None else target.role[:, 1:]
        )
        terminated = (
            time_outs_as_terminal(batch.terminated, batch.filled) if self.cfg.time_out_terminal else batch.terminated
        )
        return td_lambda_targets(batch.reward, terminated, q_tot_next, batch.filled, self.cfg.gamma, self.cfg.td_lambda)

    def contrastive_update(self, chunks: list[tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]]) -> float:
        """k-means per (episode, step) over its living agents' embeddings, then L_role on the
        online role encoder against the momentum keys (ACORM; see role_encoder.py).
        ``chunks``: (embedding [B, T+1, N, H], obs, filled [B, T]) per chunk of the sample."""
        rows_e, rows_group, offset = [], [], 0
        for embedding, obs, filled in chunks:
            B, T1, N, H = embedding.shape
            step_valid = torch.cat([filled, torch.zeros_like(filled[:, :1])], dim=1) > 0  # [B, T+1]
            rows = step_valid.unsqueeze(-1) & obs["ally_alive"]  # [B, T+1, N]
            group = offset + torch.arange(B * T1, device=embedding.device).reshape(B, T1, 1).expand(B, T1, N)[rows]
            rows_e.append(embedding[rows])  # [M, H]
            rows_group.append(group)
            offset += B * T1
        e, group = torch.cat(rows_e), torch.cat(rows_group)
        labels = kmeans_labels(e, self.cfg.n_clusters, seed=self.seed + self.updates, group=group)
        role = self.model.role
        loss_value = 0.0
        for _ in range(self.cfg.role_updates):
            loss = contrastive_role_loss(role(e), role.keys(e), labels, role.W, group=group)
            self.role_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.role_params, self.cfg.grad_clip)
            self.role_optimizer.step()
            role.momentum_update(self.cfg.momentum_tau)
            loss_value = float(loss.detach())
        return loss_value
