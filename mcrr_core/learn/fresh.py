"""A freshly initialised (untrained) checkpoint: for tests, benchmarks and tool development."""

from __future__ import annotations

from pathlib import Path

from .config import config_from_dict
from .trainer import Trainer
from .transfer import make_explainer, orthogonal_task_representations


def save_untrained_checkpoint(
    out_dir: str | Path, variant: str = "mcrr", source_tasks=("2s3z", "3s5z"), seed: int = 0, **model
) -> Path:
    """Writes OUT/model/ with random weights and orthogonal source representations."""
    from ..env.maps import get_map

    cfg = config_from_dict(
        {
            "run": {
                "name": Path(out_dir).name,
                "variant": variant,
                "series": get_map(source_tasks[0]).series,
                "source_tasks": list(source_tasks),
                "seed": seed,
                "total_env_steps": 0,
            },
            "model": model,
        }
    )
    import torch

    threads = torch.get_num_threads()
    trainer = Trainer(cfg, out_dir, log=lambda *_: None)
    torch.set_num_threads(threads)  # Trainer sets run.threads; leave the caller's setting alone
    if cfg.flags.task_rep:
        trainer.task_reps = orthogonal_task_representations(len(source_tasks), cfg.model.task_dim, seed)
        trainer.forward_model = make_explainer(cfg)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return trainer.save_model()
