"""Progress lines of a training run: throughput, recent and greedy win rates, ETA, and the
warnings of a run going wrong (win rates collapsing below the best, values diverging)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ..env.maps import short_task_name
from .evaluation import above_bound_text, fell_below_best, mean_win_rate, values_above_bound

if TYPE_CHECKING:
    from .trainer import Trainer

COLLAPSE_MIN_BEST = 0.2  # a run must have won this much (mean greedy source win rate) to collapse
PRINT_EVERY_S = 10.0  # seconds between progress lines


class ProgressReporter:
    """Prints a progress line at most every PRINT_EVERY_S seconds (and at the end of the run),
    with the env-step and episode rates since the previous line."""

    def __init__(self, trainer: Trainer):
        self.trainer = trainer
        self.last_print = 0.0
        self.steps, self.episodes, self.time = trainer.env_steps, trainer.episodes, time.perf_counter()

    def maybe_print(self, pause_at: int, force: bool = False) -> None:
        now = time.perf_counter()
        if now - self.last_print <= PRINT_EVERY_S and not force:
            return
        t = self.trainer
        span = max(1e-9, now - self.time)
        rate = (t.env_steps - self.steps) / span
        episode_rate = (t.episodes - self.episodes) / span
        self.steps, self.episodes, self.time, self.last_print = t.env_steps, t.episodes, now, now
        t.log(progress_line(t, rate, episode_rate, pause_at))


def progress_line(t: Trainer, rate: float, episode_rate: float, pause_at: int) -> str:
    total = t.cfg.run.total_env_steps
    eta = max(0, pause_at - t.env_steps) / max(rate, 1e-9)
    until = "" if pause_at == total else f" (--until {pause_at:,})"
    wins = " ".join(f"{short_task_name(s.name)}:{np.mean(s.recent_wins) if s.recent_wins else 0:.2f}" for s in t.tasks)
    greedy = " ".join(f"{short_task_name(k)}:{v['win_rate']:.2f}" for k, v in t.last_eval.items())
    td = t.last_losses.get("td_loss")
    return (
        f"step {t.env_steps:,}/{total:,}{until} | {rate:,.0f} env steps/s, {episode_rate:.1f} episodes/s | "
        f"{t.iterations} it | recent win {wins} | greedy {greedy} | "
        f"td {td if td is None else round(td, 4)} | ETA {eta / 60:.1f} min{collapse_warning(t)}"
        f"{value_warning(t)}"
    )


def collapse_warning(t: Trainer) -> str:
    """' | WARNING ...' while the last greedy evaluation's mean source win rate is below half
    of the best one (a run whose values diverged), else ''."""
    best = t.best["mean_win_rate"]
    last = mean_win_rate(t.last_eval) if t.last_eval else None
    if best < COLLAPSE_MIN_BEST or last is None or not fell_below_best(best, last):
        return ""
    kept = f", weights kept in {t.out / 'best'}" if t.cfg.train.keep_best else ""
    return (
        f" | WARNING: greedy mean {last:.2f} is below half of the best {best:.2f} at step {t.best['env_steps']:,}{kept}"
    )


def value_warning(t: Trainer) -> str:
    """' | WARNING ...' while the last greedy evaluation found a first-step Q_tot above what
    any episode can return (the values are diverging, before the win rates show it), else ''."""
    above = values_above_bound(t.last_eval)
    if not above:
        return ""
    bound = t.last_eval[next(iter(above))]["return_bound"]  # one rule (reward_scale_rate) for all maps
    tasks = ", ".join(f"{task} {q:.1f}" for task, q in above.items())
    return f" | WARNING: Q_tot of the first step ({tasks}) is {above_bound_text(bound)}: values diverging"
