"""Fixtures that code makes: small untrained checkpoints written with the project's own save
functions in temporary folders, and a checkpoint with planted diverged values. No test reads a
research run from checkpoints/ (tests/test_shipped_checkpoints.py checks those on their own)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mcrr_core import checkpoint as ckpt
from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.learn.loading import load_trained
from mcrr_core.learn.transfer import save_fitted_task_reps

SMALL_MODEL = {"hidden": 16, "heads": 2, "role_dim": 8, "task_dim": 4, "mixer_embed": 8}
# the state-value bias of the mixer's last layer: Q_tot = (mixing of the agents' Qs) + V(s)
VALUE_BIAS = "model.mixer.hyper_b2.2.bias"
RETURN_BOUND = 20.0  # the largest normalised return an episode can bring (SMAC scaling)


@pytest.fixture(scope="session")
def untrained_3m(tmp_path_factory) -> Path:
    """An untrained mcrr checkpoint with source tasks 3m and 4m (random weights, orthogonal
    representations). Read-only for the tests that share it."""
    return save_untrained_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "mcrr-3m-4m", source_tasks=("3m", "4m"), **SMALL_MODEL
    )


@pytest.fixture(scope="session")
def untrained_m_with_unseen(tmp_path_factory) -> Path:
    """An untrained mcrr checkpoint of the M series, the demo's tasks: sources 5m and 5m_vs_6m,
    and the unseen 9m_vs_10m with a stored representation (the sources' mean, as a fit would
    store it), so it can be replayed without fitting."""
    path = save_untrained_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "mcrr-M-small", source_tasks=("5m", "5m_vs_6m"), **SMALL_MODEL
    )
    loaded = load_trained(path)
    reps = torch.tensor([loaded.checkpoint.task_reps[t]["z"] for t in loaded.source_tasks])
    save_fitted_task_reps(
        loaded,
        {
            "9m_vs_10m": {
                "z": reps.mean(0).tolist(),
                "kind": "fitted",
                "fit_loss": None,
                "weights": {t: 0.5 for t in loaded.source_tasks},
            }
        },
    )
    return path


def plant_value_offset(path: Path, offset: float) -> Path:
    """Adds `offset` to the mixer's state value V(s), so that every Q_tot is `offset` higher;
    re-saved with the project's save function, with a metric log that tells the same story
    (evaluations whose first-step Q_tot climbs past the bound while the win rate falls to 0)."""
    c = ckpt.load_checkpoint(path)
    weights = dict(c.weights)
    weights[VALUE_BIAS] = weights[VALUE_BIAS] + offset
    tasks = list(c.config["train_config"]["run"]["source_tasks"])
    log = [
        {
            "env_steps": 1000 * (k + 1),
            "eval": {
                t: {
                    "win_rate": win,
                    "return": 20.0 * win,
                    "q_tot_start": q,
                    "discounted_return": 15.0 * win,
                    "return_bound": RETURN_BOUND,
                    "episodes": 32,
                }
                for t in tasks
            },
        }
        for k, (win, q) in enumerate([(0.9, 15.0), (0.9, 17.0), (0.2, 24.0), (0.0, 15.0 + offset)])
    ]
    metrics = "".join(json.dumps(r) + "\n" for r in log).encode()
    ckpt.save_checkpoint(
        path,
        config=c.config,
        weights=weights,
        task_reps=c.task_reps,
        train_state=c.train_state,
        provenance=c.provenance,
        metrics_jsonl=metrics,
    )
    return path


@pytest.fixture(scope="session")
def diverged_5m(tmp_path_factory) -> Path:
    """An untrained mcrr checkpoint on 5m and 5m_vs_6m whose values are planted far above any
    return (V(s) + 50), as in a run whose values diverged."""
    path = save_untrained_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "diverged", source_tasks=("5m", "5m_vs_6m"), **SMALL_MODEL
    )
    return plant_value_offset(path, 50.0)


@pytest.fixture(scope="session")
def healthy_5m(tmp_path_factory) -> Path:
    """The same untrained checkpoint without the planted offset: its values stay near 0."""
    return save_untrained_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "healthy", source_tasks=("5m", "5m_vs_6m"), **SMALL_MODEL
    )
