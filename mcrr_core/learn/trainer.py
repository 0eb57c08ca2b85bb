"""Multi-task MCRR training (Algorithm A1): task-representation stage, then per iteration and
per source task: collect episodes into the task's buffer, one TD update on a batch of that task
(+ the contrastive role update every T_d updates). Evaluates, logs metrics.jsonl, checkpoints,
and resumes exactly from a checkpoint (buffers, simulators, partial episodes and RNGs included).

Run directory OUT/:
    resume/        full state for `mcrr train --resume` (weights, optimisers, buffers, ...)
    model/         the trained model alone (config, weights, task representations, metrics,
                   provenance); this is what `evaluate`, `transfer` and `replay` read
    best/          the same for the evaluation with the highest mean greedy source win rate so
                   far (train.keep_best): a run whose values later diverge keeps what it learnt
    metrics.jsonl  one JSON object per evaluation
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .. import checkpoint as ckpt
from ..env.combat_env import CombatEnv
from . import run_checkpoints
from .collector import evaluate_greedy
from .config import TrainConfig
from .evaluation import mean_win_rate
from .iteration import run_task_iteration
from .learner import Learner
from .model import MCRRModel
from .progress import ProgressReporter, progress_line
from .run_folder import RunFolder
from .stop_signal import StopOnSignal
from .task_slot import TaskSlot
from .transfer import train_task_representations


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def epsilon(cfg: TrainConfig, task_steps: int) -> float:
    tc = cfg.train
    frac = min(1.0, task_steps / max(1, tc.eps_anneal_steps))
    return tc.eps_start + frac * (tc.eps_end - tc.eps_start)


class Trainer:
    def __init__(
        self,
        cfg: TrainConfig,
        out_dir: str | Path,
        log=print,
        command: list[str] | None = None,
        restart: bool = False,
        device: torch.device | None = None,
    ):
        self.cfg = cfg
        self.out = Path(out_dir)
        self.run_folder = RunFolder(self.out)
        self.restart = restart  # a fresh start may clear an earlier run's metrics in out_dir
        self.started = False  # train() ran, or the state was resumed: out_dir holds this run
        self.log = log
        self.command = command
        torch.set_num_threads(cfg.run.threads)
        torch.manual_seed(cfg.run.seed)
        # the networks' device (learn/device.py): a runtime setting, like the threads, not in cfg
        self.device = torch.device("cpu") if device is None else device
        self.model = MCRRModel(cfg.model, cfg.flags).to(self.device)
        self.learner = Learner(self.model, cfg.train, seed=cfg.run.seed, n_tasks=len(cfg.run.source_tasks))
        self.tasks = [TaskSlot(k, name, cfg) for k, name in enumerate(cfg.run.source_tasks)]
        self.series = cfg.run.series
        self.rng = np.random.default_rng(cfg.run.seed + 17)
        self.task_reps: torch.Tensor | None = None  # [K, task_dim] or None (qmix)
        self.forward_model = None
        self.env_steps = 0
        self.episodes = 0
        self.iterations = 0
        self.evaluations = 0
        self.next_eval = 0
        self.next_save = cfg.train.save_interval_steps
        self.wall_time = 0.0
        self.cpu_time = 0.0
        self.last_eval: dict = {}
        self.last_losses: dict = {}
        # per source task and update statistic: (sum, count) since the last evaluation
        # (metrics.jsonl "task_losses" holds their means; not saved in resume/, restart empty)
        self.loss_sums: dict[str, dict[str, list[float]]] = {}
        # the evaluation with the highest mean greedy win rate over the source tasks (best/)
        self.best: dict = {"mean_win_rate": 0.0, "env_steps": None}
        self.stopped_by: str | None = None  # what stopped train() early (a signal, --until), if any
        # Provenance of a run that spans several processes (resumes, machines, code versions):
        # one record per process, this one last. The code version is read now, at start.
        self.history: list[dict] = []
        self.segment = {
            "command": list(sys.argv if command is None else command),
            **ckpt.git_info(),
            "from_env_steps": 0,
            "started_unix": time.time(),
        }

    # ------------------------------------------------------------------ stages
    def task_rep(self, k: int) -> torch.Tensor | None:
        return None if self.task_reps is None else self.task_reps[k].to(self.device)

    def initialise_from_checkpoint(self) -> None:
        """Role-aided initialisation (paper Figure 2): weights and task representations of a
        trained checkpoint; an unseen task without a fitted representation is fitted first."""
        from .loading import load_trained
        from .transfer import transfer_tasks

        init = load_trained(self.cfg.run.init_from, self.device)
        if init.cfg.run.variant != self.cfg.run.variant or init.cfg.model != self.cfg.model:
            raise ValueError(
                f"run.init_from: {init.path} is a {init.cfg.run.variant} model with other "
                f"network sizes; fine-tuning needs the same variant and [model] section"
            )
        self.model.load_state_dict(init.model.state_dict())
        self.learner.target.load_state_dict(init.model.state_dict())
        if self.cfg.flags.task_rep:
            missing = [t for t in self.cfg.run.source_tasks if not init.has_task_rep(t)]
            if missing:
                transfer_tasks(init, missing, log=self.log)
            self.task_reps = torch.stack([init.task_rep(t) for t in self.cfg.run.source_tasks])
            self.forward_model = init.forward_model
        self.log(f"initialised from {init.path} ({init.cfg.run.variant}, trained on {', '.join(init.source_tasks)})")

    def prepare_task_representations(self) -> None:
        if self.cfg.run.init_from and self.env_steps == 0 and self.iterations == 0 and self.task_reps is None:
            self.initialise_from_checkpoint()
        if not self.cfg.flags.task_rep or self.task_reps is not None:
            return
        self.forward_model, self.task_reps, info = train_task_representations(
            self.cfg, log=self.log, device=self.device
        )
        self.log(f"task representations ready ({info['seconds']:.0f} s, explainer loss {info['explainer_loss']:.4f})")

    @property
    def task_repeats(self) -> list[int]:
        """Iterations of each source task per round (train.task_repeats; 1 each when empty)."""
        return self.cfg.train.task_repeats or [1] * len(self.tasks)

    @property
    def round_slots(self) -> list[TaskSlot]:
        """The task of each iteration of one round, in order."""
        return [slot for slot, n in zip(self.tasks, self.task_repeats) for _ in range(n)]

    def evaluate(self) -> dict:
        tc = self.cfg.train
        results = {}
        for slot in self.tasks:
            env = CombatEnv(
                self.cfg.task_map(slot.name),
                batch_size=tc.eval_episodes,
                seed=10_000 + self.cfg.run.seed * 100 + self.evaluations,
            )
            results[slot.name] = evaluate_greedy(self.model, env, self.task_rep(slot.index), gamma=tc.gamma)
        self.evaluations += 1
        return results

    # ------------------------------------------------------------------ the loop
    def train(self, stop_after_iterations: int | None = None, until_env_steps: int | None = None) -> Path:
        """Train to run.total_env_steps (or pause after a number of iterations: saves resume/).
        until_env_steps pauses at the first iteration boundary at or past that many env steps
        (resume/ and model/ saved; equal budgets across runs). SIGTERM or Ctrl-C stops at the
        end of the current iteration after saving resume/ and model/. The run folder is locked
        for the whole call: one writer per run folder."""
        self.run_folder.lock()
        try:
            if not self.started:
                self.run_folder.check_fresh_start(self.restart)
                self.started = True
            with StopOnSignal() as stop:
                return self._train(stop_after_iterations, until_env_steps, stop)
        finally:
            self.run_folder.unlock()

    def _train(self, stop_after_iterations, until_env_steps, stop) -> Path:
        cfg, tc = self.cfg, self.cfg.train
        start_wall, start_cpu = time.perf_counter(), cpu_seconds()
        base_wall, base_cpu = self.wall_time, self.cpu_time
        self.prepare_task_representations()
        total = cfg.run.total_env_steps
        pause_at = total if until_env_steps is None else min(total, until_env_steps)  # what the ETA counts to
        progress = ProgressReporter(self)
        while self.env_steps < total:
            self.run_round()
            self.wall_time = base_wall + time.perf_counter() - start_wall
            self.cpu_time = base_cpu + cpu_seconds() - start_cpu
            if self.env_steps >= self.next_eval or self.env_steps >= total:
                self.record_evaluation()
                self.next_eval += tc.eval_interval_steps
            progress.maybe_print(pause_at, force=self.env_steps >= total)
            if self.env_steps >= self.next_save and self.env_steps < total:
                self.save_resume()
                self.save_model()
                self.next_save += tc.save_interval_steps
            if stop_after_iterations is not None and self.iterations >= stop_after_iterations:
                return self.save_resume()
            if until_env_steps is not None and self.env_steps >= until_env_steps and self.env_steps < total:
                stop.requested = f"--until {until_env_steps:,}"
            if stop.requested:
                self.stopped_by = stop.requested
                self.log(
                    f"stopping at step {self.env_steps:,} ({stop.requested}); "
                    f"continue with: mcrr train --resume --out {self.out}"
                )
                self.save_resume()
                return self.save_model()
        self.save_resume()
        return self.save_model()

    def run_round(self) -> None:
        """One iteration of each source task (train.task_repeats of them per task)."""
        for slot in self.round_slots:
            stats, losses = run_task_iteration(
                slot,
                self.model,
                self.learner,
                self.task_rep(slot.index),
                epsilon(self.cfg, slot.env_steps),
                self.cfg.train,
                self.rng,
            )
            slot.env_steps += stats["env_steps"]
            self.episodes += stats["episodes"]
            self.env_steps += stats["env_steps"]
            slot.recent_wins.append(stats["win_rate"])
            if losses is not None:
                self.last_losses = losses
                self.add_task_losses(slot.name, losses)
        self.iterations += 1

    def add_task_losses(self, task: str, losses: dict) -> None:
        sums = self.loss_sums.setdefault(task, {})
        for key, value in losses.items():
            total = sums.setdefault(key, [0.0, 0])
            total[0] += value
            total[1] += 1

    def take_task_losses(self) -> dict[str, dict[str, float]]:
        """Mean update statistics of each task since the last call, then start afresh:
        {task: {"td_loss", "grad_norm", "q_tot", "role_loss" (over the updates that ran it),
        "updates"}}. grad_norm is before clipping; in a train.task_gradients = "balanced" run it
        is after the scale "grad_scale" (divide by it for the raw norm)."""
        out = {
            task: {key: total / n for key, (total, n) in sums.items()} | {"updates": sums["td_loss"][1]}
            for task, sums in self.loss_sums.items()
        }
        self.loss_sums = {}
        return out

    def record_evaluation(self) -> None:
        results = self.evaluate()
        self.last_eval = results
        record = {
            "env_steps": self.env_steps,
            "iterations": self.iterations,
            "updates": self.learner.updates,
            "wall_s": round(self.wall_time, 2),
            "env_steps_per_s": round(self.env_steps / max(1e-9, self.wall_time), 1),
            "eval": results,
            "losses": self.last_losses,
            "task_losses": self.take_task_losses(),
            "task_steps": {s.name: s.env_steps for s in self.tasks},
        }
        self.run_folder.append_metrics(record)
        mean = mean_win_rate(results)
        if self.cfg.train.keep_best and mean > self.best["mean_win_rate"]:
            self.best = {"mean_win_rate": mean, "env_steps": self.env_steps}
            self.save_model(self.out / "best", quiet=True)

    def print_progress(self, rate: float, episode_rate: float, pause_at: int) -> None:
        self.log(progress_line(self, rate, episode_rate, pause_at))

    # ------------------------------------------------------------------ checkpoints
    def process_history(self) -> list[dict]:
        """One record per process of this run, this one last."""
        return self.history + [dict(self.segment, to_env_steps=self.env_steps)]

    def save_model(self, path: Path | None = None, quiet: bool = False) -> Path:
        """The model alone, to model/ (the last weights) or another path (best/)."""
        path = run_checkpoints.save_model(self, self.out / "model" if path is None else path)
        if not quiet:
            self.log(f"saved model checkpoint {path}")
        return path

    def save_resume(self) -> Path:
        return run_checkpoints.save_resume(self, self.out / "resume")

    @classmethod
    def resume(
        cls,
        out_dir: str | Path,
        log=print,
        command=None,
        threads: int | None = None,
        total_env_steps: int | None = None,
        device: torch.device | None = None,
    ) -> Trainer:
        """Continue the run saved in out_dir/resume (on ``device``, whichever the run started
        on). total_env_steps raises the run's budget
        (run.total_env_steps) to train a finished or paused run further; nothing else of its
        config changes. The run folder stays locked from here to the end of train()."""
        folder = RunFolder(out_dir)
        folder.lock()
        try:
            path = folder.out / "resume"
            c = ckpt.load_checkpoint(path)
            cfg = run_checkpoints.read_resume_config(c)
            ts = run_checkpoints.check_train_state(c, len(cfg.run.source_tasks))
            if threads:
                cfg.run.threads = threads  # a runtime setting; the run's results do not depend on it
            self = cls(cfg, out_dir, log=log, command=command, device=device)
            self.run_folder, self.started = folder, True
            run_checkpoints.restore_resume(self, c, ts)
            if total_env_steps is not None:
                if total_env_steps <= self.env_steps:
                    raise ValueError(
                        f"--total {total_env_steps:,}: expected more env steps than the "
                        f"{self.env_steps:,} that {path} already has"
                    )
                self.cfg.run.total_env_steps = total_env_steps
            folder.trim_metrics(self.env_steps)
        except BaseException:
            folder.unlock()
            raise
        log(
            f"resumed {path} at step {self.env_steps:,} (iteration {self.iterations})"
            + ("" if ts["buffers_saved"] else "; replay buffers were not saved and start empty")
        )
        return self
