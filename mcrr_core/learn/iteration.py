"""One training iteration on one task: collect episodes into the task's buffer, then one TD
update on a batch of it (shared by the trainer and `mcrr bench train`).

(Overlapping the collection with the update in a second thread does not pay:
the acting loop is many small torch calls that hold the GIL. More simulator copies per task
batch the acting instead: 16 copies give 1.4x the env steps/s of 8 on 3m.)"""

from __future__ import annotations

import numpy as np
import torch

from .config import TrainSection
from .learner import Learner
from .model import MCRRModel


def run_task_iteration(
    slot,
    model: MCRRModel,
    learner: Learner,
    z_task: torch.Tensor | None,
    epsilon: float,
    tc: TrainSection,
    rng: np.random.Generator,
) -> tuple[dict, dict | None]:
    """Returns (collection stats, update losses or None while the buffer is too small)."""
    stats = slot.collector.collect(model, z_task, epsilon, tc.episodes_per_iteration, slot.buffer)
    losses = None
    if slot.buffer.size >= tc.batch_episodes:
        batch = slot.buffer.batches(slot.buffer.sample_indices(tc.batch_episodes, rng), tc.length_chunks)
        losses = learner.update(batch, slot.slot_entity, z_task, task=slot.index)
    return stats, losses
