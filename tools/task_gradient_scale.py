"""How large each source task's TD steps are under the run's shared Adam normaliser.

Adam divides each parameter's gradient by the root of its running mean square (``exp_avg_sq``).
In multi-task training that running mean is shared: it mixes the squared gradients of every
task, weighted by how often each task is updated. A task whose gradients are smaller than the
others' then takes smaller steps than it would alone, where the normaliser is its own. This tool
measures that from a run's resume state:

    .venv/bin/python tools/task_gradient_scale.py runs/RUN
        [--episodes 64] [--batches 16] [--epsilon 0.05]

For each source task it collects episodes with the saved weights (epsilon-greedy, into an empty
buffer: the series runs do not save their buffers), computes the TD gradient of several sampled
batches (clipped at train.grad_clip as in training, no step), and prints

- ``|g|``: the mean clipped gradient norm;
- ``v_task / v_adam``: the median over parameters of the task's mean squared gradient over
  the saved ``exp_avg_sq`` (bias-corrected) of the Adam that steps the task (the shared one, or
  the task's own with train.task_gradients = "own_adam"; with "balanced" the gradients are
  first scaled as the run scales them, by its saved running norms);
- ``step scale``: the median over parameters of sqrt(v_task / v_adam): how large the task's
  Adam steps are beside those of a normaliser fitted to its own gradients.

The median runs below 1 even for a task trained alone (0.62 for a single-task 5m_vs_6m run;
docs/research/diagnostics-5m_vs_6m.md section 8), so compare the tasks of one run. The run directory
is not written to: its resume/ is copied to a temporary folder.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from mcrr_core.learn.trainer import Trainer


def flat_gradient(params: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in params])


def adam_second_moment(optimizer: torch.optim.Adam, params: list[torch.Tensor]) -> torch.Tensor:
    """Bias-corrected exp_avg_sq of every parameter, flattened in ``params`` order."""
    beta2 = optimizer.param_groups[0]["betas"][1]
    parts = []
    for p in params:
        state = optimizer.state[p]
        step = float(state["step"])
        parts.append((state["exp_avg_sq"] / (1 - beta2**step)).reshape(-1))
    return torch.cat(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run directory with resume/ (runs/NAME or training-state/NAME)")
    ap.add_argument("--episodes", type=int, default=64, help="episodes collected per task")
    ap.add_argument("--batches", type=int, default=16, help="sampled batches per task")
    ap.add_argument("--epsilon", type=float, default=0.05, help="exploration while collecting")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    source = Path(args.run) / "resume"
    if not (source / "train_state.json").exists():
        raise SystemExit(f"{source}: expected a resumable checkpoint (train_state.json missing)")
    with tempfile.TemporaryDirectory() as tmp:
        shutil.copytree(source, Path(tmp) / "resume")
        trainer = Trainer.resume(tmp, log=lambda *_: None, threads=args.threads)
        learner, tc = trainer.learner, trainer.cfg.train
        params = learner.td_params
        rng = np.random.default_rng(0)
        shares = trainer.task_repeats
        print(
            f"{args.run}: {learner.updates:,} updates, task shares {shares}, "
            f"{sum(p.numel() for p in params):,} TD parameters"
        )
        print(f"{'task':<12} {'|g|':>7} {'v_task/v_adam':>14} {'step scale':>11} {'td loss':>8}")
        for slot in trainer.tasks:
            z = trainer.task_rep(slot.index)
            while slot.buffer.size < args.episodes:
                slot.collector.collect(trainer.model, z, args.epsilon, tc.episodes_per_iteration, slot.buffer)
            v_adam = adam_second_moment(learner.optimizer_of(slot.index), params)  # shared or the task's own
            squares, norms, losses = torch.zeros_like(v_adam), [], []
            for _ in range(args.batches):
                batch = slot.buffer.batches(slot.buffer.sample_indices(tc.batch_episodes, rng), tc.length_chunks)
                stats, _ = learner.td_gradient(batch, slot.slot_entity, z)
                if tc.task_gradients == "balanced":
                    learner.scale_td_gradients(learner.balance_scale(slot.index))
                torch.nn.utils.clip_grad_norm_(params, tc.grad_clip)  # as the update clips
                g = flat_gradient(params)
                squares += g * g
                norms.append(float(g.norm()))
                losses.append(stats["td_loss"])
            ratio = (squares / args.batches) / v_adam.clamp_min(1e-20)
            print(
                f"{slot.name:<12} {np.mean(norms):7.3f} {float(ratio.median()):14.3f} "
                f"{float(ratio.sqrt().median()):11.3f} {np.mean(losses):8.4f}"
            )


if __name__ == "__main__":
    main()
