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

import json
import resource
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from .. import checkpoint as ckpt
from ..atomic_io import append_jsonl
from ..env.combat_env import CombatEnv
from ..env.maps import short_task_name
from .collector import EpisodeCollector, evaluate_greedy
from .config import TrainConfig, config_from_dict
from .episode_buffer import EpisodeBuffer
from .evaluation import above_bound_text, fell_below_best, mean_win_rate, values_above_bound
from .iteration import run_task_iteration
from .learner import Learner
from .model import MCRRModel
from .transfer import make_explainer, train_task_representations


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class TaskSlot:
    """Everything one source task owns during training."""

    def __init__(self, index: int, name: str, cfg: TrainConfig):
        self.index, self.name = index, name
        seed = cfg.run.seed * 7919 + 101 * index
        self.env = CombatEnv(cfg.task_map(name), batch_size=cfg.train.envs_per_task, seed=seed)
        self.collector = EpisodeCollector(self.env, np.random.default_rng(seed + 1))
        self.buffer = EpisodeBuffer(self.env, cfg.train.buffer_episodes)
        self.slot_entity = torch.from_numpy(self.env.slot_entity)
        self.env_steps = 0
        self.recent_wins: deque = deque(maxlen=64)

    def state_tensors(self) -> dict[str, torch.Tensor]:
        c = self.collector
        out = {f"env.{k}": torch.from_numpy(v) for k, v in self.env.state_arrays().items()}
        out.update({f"stage.{k}": torch.from_numpy(v.copy()) for k, v in c.stage_obs.items()})
        out.update({"stage.actions": torch.from_numpy(c.stage_actions.copy()),
                    "stage.reward": torch.from_numpy(c.stage_reward.copy()),
                    "stage.t": torch.from_numpy(c.t.copy())})
        if c.hidden is not None:
            out["stage.hidden"] = c.hidden.clone()
        return out

    def load_state_tensors(self, t: dict[str, torch.Tensor]) -> None:
        c = self.collector
        self.env.load_state_arrays({k[4:]: v.numpy() for k, v in t.items() if k.startswith("env.")})
        for k in c.stage_obs:
            c.stage_obs[k][:] = t[f"stage.{k}"].numpy()
        c.stage_actions[:] = t["stage.actions"].numpy()
        c.stage_reward[:] = t["stage.reward"].numpy()
        c.t[:] = t["stage.t"].numpy()
        c.hidden = t["stage.hidden"].clone() if "stage.hidden" in t else None


class StopOnSignal:
    """Turns SIGTERM / SIGINT into a request to stop at the next iteration boundary."""

    def __init__(self):
        self.requested: str | None = None
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):
        self.requested = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False


COLLAPSE_MIN_BEST = 0.2     # a run must have won this much (mean greedy source win rate) to collapse


def epsilon(cfg: TrainConfig, task_steps: int) -> float:
    tc = cfg.train
    frac = min(1.0, task_steps / max(1, tc.eps_anneal_steps))
    return tc.eps_start + frac * (tc.eps_end - tc.eps_start)


class Trainer:
    def __init__(self, cfg: TrainConfig, out_dir: str | Path, log=print, command: list[str] | None = None):
        self.cfg = cfg
        self.out = Path(out_dir)
        self.log = log
        self.command = command
        torch.set_num_threads(cfg.run.threads)
        torch.manual_seed(cfg.run.seed)
        self.model = MCRRModel(cfg.model, cfg.flags)
        self.learner = Learner(self.model, cfg.train, seed=cfg.run.seed, n_tasks=len(cfg.run.source_tasks))
        self.tasks = [TaskSlot(k, name, cfg) for k, name in enumerate(cfg.run.source_tasks)]
        self.series = cfg.run.series
        self.rng = np.random.default_rng(cfg.run.seed + 17)
        self.task_reps: torch.Tensor | None = None    # [K, task_dim] or None (qmix)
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
        self.stopped_by: str | None = None      # what stopped train() early (a signal, --until), if any
        # Provenance of a run that spans several processes (resumes, machines, code versions):
        # one record per process, this one last. The code version is read now, at start.
        self.history: list[dict] = []
        self.segment = {"command": list(sys.argv if command is None else command), **ckpt.git_info(),
                        "from_env_steps": 0, "started_unix": time.time()}

    # ------------------------------------------------------------------ stages
    def task_rep(self, k: int) -> torch.Tensor | None:
        return None if self.task_reps is None else self.task_reps[k]

    def initialise_from_checkpoint(self) -> None:
        """Role-aided initialisation (paper Figure 2): weights and task representations of a
        trained checkpoint; an unseen task without a fitted representation is fitted first."""
        from .transfer import transfer_tasks
        from .loading import load_trained
        init = load_trained(self.cfg.run.init_from)
        if init.cfg.run.variant != self.cfg.run.variant or init.cfg.model != self.cfg.model:
            raise ValueError(f"run.init_from: {init.path} is a {init.cfg.run.variant} model with other "
                             f"network sizes; fine-tuning needs the same variant and [model] section")
        self.model.load_state_dict(init.model.state_dict())
        self.learner.target.load_state_dict(init.model.state_dict())
        if self.cfg.flags.task_rep:
            missing = [t for t in self.cfg.run.source_tasks if not init.has_task_rep(t)]
            if missing:
                transfer_tasks(init, missing, log=self.log)
            self.task_reps = torch.stack([init.task_rep(t) for t in self.cfg.run.source_tasks])
            self.forward_model = init.forward_model
        self.log(f"initialised from {init.path} ({init.cfg.run.variant}, trained on "
                 f"{', '.join(init.source_tasks)})")

    def prepare_task_representations(self) -> None:
        if self.cfg.run.init_from and self.env_steps == 0 and self.iterations == 0 and self.task_reps is None:
            self.initialise_from_checkpoint()
        if not self.cfg.flags.task_rep or self.task_reps is not None:
            return
        self.forward_model, self.task_reps, info = train_task_representations(self.cfg, log=self.log)
        self.log(f"task representations ready ({info['seconds']:.0f} s, explainer loss "
                 f"{info['explainer_loss']:.4f})")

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
            env = CombatEnv(self.cfg.task_map(slot.name), batch_size=tc.eval_episodes,
                            seed=10_000 + self.cfg.run.seed * 100 + self.evaluations)
            results[slot.name] = evaluate_greedy(self.model, env, self.task_rep(slot.index), gamma=tc.gamma)
        self.evaluations += 1
        return results

    def train(self, stop_after_iterations: int | None = None, until_env_steps: int | None = None) -> Path:
        """Train to run.total_env_steps (or pause after a number of iterations: saves resume/).
        until_env_steps pauses at the first iteration boundary at or past that many env steps
        (resume/ and model/ saved; equal budgets across runs). SIGTERM or Ctrl-C stops at the
        end of the current iteration after saving resume/ and model/."""
        with StopOnSignal() as stop:
            return self._train(stop_after_iterations, until_env_steps, stop)

    def _train(self, stop_after_iterations, until_env_steps, stop) -> Path:
        cfg, tc = self.cfg, self.cfg.train
        start_wall, start_cpu = time.perf_counter(), cpu_seconds()
        base_wall, base_cpu = self.wall_time, self.cpu_time
        self.prepare_task_representations()
        self.out.mkdir(parents=True, exist_ok=True)
        total = cfg.run.total_env_steps
        pause_at = total if until_env_steps is None else min(total, until_env_steps)  # what the ETA counts to
        last_print = 0.0
        steps_at_print, episodes_at_print, time_at_print = self.env_steps, self.episodes, time.perf_counter()
        while self.env_steps < total:
            for slot in self.round_slots:
                stats, losses = run_task_iteration(slot, self.model, self.learner, self.task_rep(slot.index),
                                                   epsilon(cfg, slot.env_steps), tc, self.rng)
                slot.env_steps += stats["env_steps"]
                self.episodes += stats["episodes"]
                self.env_steps += stats["env_steps"]
                slot.recent_wins.append(stats["win_rate"])
                if losses is not None:
                    self.last_losses = losses
                    self.add_task_losses(slot.name, losses)
            self.iterations += 1
            self.wall_time = base_wall + time.perf_counter() - start_wall
            self.cpu_time = base_cpu + cpu_seconds() - start_cpu
            if self.env_steps >= self.next_eval or self.env_steps >= total:
                self.record_evaluation()
                self.next_eval += tc.eval_interval_steps
            now = time.perf_counter()
            if now - last_print > 10 or self.env_steps >= total:
                span = max(1e-9, now - time_at_print)
                rate = (self.env_steps - steps_at_print) / span
                episode_rate = (self.episodes - episodes_at_print) / span
                steps_at_print, episodes_at_print, time_at_print, last_print = self.env_steps, self.episodes, now, now
                self.print_progress(rate, episode_rate, pause_at)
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
                self.log(f"stopping at step {self.env_steps:,} ({stop.requested}); "
                         f"continue with: mcrr train --resume --out {self.out}")
                self.save_resume()
                return self.save_model()
        self.save_resume()
        return self.save_model()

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
        out = {task: {key: total / n for key, (total, n) in sums.items()} | {"updates": sums["td_loss"][1]}
               for task, sums in self.loss_sums.items()}
        self.loss_sums = {}
        return out

    def record_evaluation(self) -> None:
        results = self.evaluate()
        self.last_eval = results
        record = {"env_steps": self.env_steps, "iterations": self.iterations,
                  "updates": self.learner.updates, "wall_s": round(self.wall_time, 2),
                  "env_steps_per_s": round(self.env_steps / max(1e-9, self.wall_time), 1),
                  "eval": results, "losses": self.last_losses, "task_losses": self.take_task_losses(),
                  "task_steps": {s.name: s.env_steps for s in self.tasks}}
        append_jsonl(self.out / "metrics.jsonl", record)
        mean = mean_win_rate(results)
        if self.cfg.train.keep_best and mean > self.best["mean_win_rate"]:
            self.best = {"mean_win_rate": mean, "env_steps": self.env_steps}
            self.save_model(self.out / "best", quiet=True)

    def print_progress(self, rate: float, episode_rate: float, pause_at: int) -> None:
        total = self.cfg.run.total_env_steps
        eta = max(0, pause_at - self.env_steps) / max(rate, 1e-9)
        until = "" if pause_at == total else f" (--until {pause_at:,})"
        wins = " ".join(f"{short_task_name(s.name)}:{np.mean(s.recent_wins) if s.recent_wins else 0:.2f}" for s in self.tasks)
        greedy = " ".join(f"{short_task_name(k)}:{v['win_rate']:.2f}" for k, v in self.last_eval.items())
        td = self.last_losses.get("td_loss")
        self.log(f"step {self.env_steps:,}/{total:,}{until} | {rate:,.0f} env steps/s, {episode_rate:.1f} episodes/s | "
                 f"{self.iterations} it | recent win {wins} | greedy {greedy} | "
                 f"td {td if td is None else round(td, 4)} | ETA {eta / 60:.1f} min{self.collapse_warning()}"
                 f"{self.value_warning()}")

    def collapse_warning(self) -> str:
        """' | WARNING ...' while the last greedy evaluation's mean source win rate is below half
        of the best one (a run whose values diverged; see docs/design.md, "Diverging values"), else ''."""
        best = self.best["mean_win_rate"]
        last = mean_win_rate(self.last_eval) if self.last_eval else None
        if best < COLLAPSE_MIN_BEST or last is None or not fell_below_best(best, last):
            return ""
        kept = f", weights kept in {self.out / 'best'}" if self.cfg.train.keep_best else ""
        return (f" | WARNING: greedy mean {last:.2f} is below half of the best "
                f"{best:.2f} at step {self.best['env_steps']:,}{kept}")

    def value_warning(self) -> str:
        """' | WARNING ...' while the last greedy evaluation found a first-step Q_tot above what
        any episode can return (the values are diverging, before the win rates show it), else ''."""
        above = values_above_bound(self.last_eval)
        if not above:
            return ""
        bound = self.last_eval[next(iter(above))]["return_bound"]      # one rule (reward_scale_rate) for all maps
        tasks = ", ".join(f"{task} {q:.1f}" for task, q in above.items())
        return f" | WARNING: Q_tot of the first step ({tasks}) is {above_bound_text(bound)}: values diverging"

    # ------------------------------------------------------------------ checkpoints
    def _task_reps_record(self) -> dict:
        if self.task_reps is None:
            return {}
        return {name: {"z": self.task_reps[k].tolist(), "weights": None, "kind": "source"}
                for k, name in enumerate(self.cfg.run.source_tasks)}

    def _config_record(self) -> dict:
        return {"format": "mcrr-run-config", "train_config": self.cfg.to_dict(), "series": self.series,
                "source_tasks": list(self.cfg.run.source_tasks)}

    def _provenance(self, **extra) -> dict:
        return ckpt.make_provenance(seeds={"run": self.cfg.run.seed},
                                    steps={"env_steps": self.env_steps, "iterations": self.iterations,
                                           "updates": self.learner.updates,
                                           **{f"env_steps/{s.name}": s.env_steps for s in self.tasks}},
                                    wall_time_s=self.wall_time, cpu_time_s=self.cpu_time,
                                    evaluation=self.last_eval, command=self.command,
                                    history=self._history(), **extra)

    def _history(self) -> list[dict]:
        return self.history + [dict(self.segment, to_env_steps=self.env_steps)]

    def _model_weights(self) -> dict[str, torch.Tensor]:
        w = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        if self.forward_model is not None:
            w.update({f"explainer.{k}": v for k, v in self.forward_model.state_dict().items()})
        return w

    def save_model(self, path: Path | None = None, quiet: bool = False) -> Path:
        """The model alone, to model/ (the last weights) or another path (best/)."""
        path = self.out / "model" if path is None else path
        metrics = self.out / "metrics.jsonl"
        extra = {}
        if self.best["env_steps"] is not None:
            extra["best"] = {"rule": "highest mean greedy win rate over the source tasks",
                             **self.best, "directory": "best"}
        ckpt.save_checkpoint(path, config=self._config_record(), weights=self._model_weights(),
                             task_reps=self._task_reps_record(), provenance=self._provenance(**extra),
                             metrics_jsonl=metrics if metrics.exists() else None)
        if not quiet:
            self.log(f"saved model checkpoint {path}")
        return path

    def _generators(self) -> dict[str, np.random.Generator]:
        """Every numpy generator of the run, by the name it is saved under."""
        out = {"trainer": self.rng}
        for s in self.tasks:
            out[f"env{s.index}"] = s.env.rng
            out[f"collector{s.index}"] = s.collector.rng
        return out

    def _td_optimizer_names(self) -> list[str]:
        """Names of the TD optimisers' states in resume/: "td", or "td.<task>" per source task."""
        if len(self.learner.optimizers) == 1:
            return ["td"]
        return [f"td.{name}" for name in self.cfg.run.source_tasks]

    def save_resume(self) -> Path:
        path = self.out / "resume"
        weights = self._model_weights()
        weights.update({f"target.{k}": v for k, v in self.learner.target.state_dict().items()})
        optim = {name: opt.state_dict() for name, opt in zip(self._td_optimizer_names(), self.learner.optimizers)}
        if self.learner.role_optimizer is not None:
            optim["role"] = self.learner.role_optimizer.state_dict()
        extra = ({f"task{s.index}_state": s.state_tensors() for s in self.tasks}
                 if self.cfg.train.resume_exact else {})
        if self.cfg.train.save_buffers:
            extra.update({f"task{s.index}_buffer": s.buffer.state_tensors() for s in self.tasks})
        train_state = {
            "env_steps": self.env_steps, "episodes": self.episodes, "iterations": self.iterations,
            "evaluations": self.evaluations,
            "next_eval": self.next_eval, "next_save": self.next_save, "updates": self.learner.updates,
            "wall_time": self.wall_time, "cpu_time": self.cpu_time, "last_eval": self.last_eval,
            "task_env_steps": [s.env_steps for s in self.tasks],
            "recent_wins": [list(s.recent_wins) for s in self.tasks],
            "buffers_saved": self.cfg.train.save_buffers, "best": self.best,
            "gradient_balance": self.learner.balance_state(),
            "history": self._history(),
            "rng": ckpt.capture_rng_state(self._generators())}
        ckpt.save_checkpoint(path, config=self._config_record(), weights=weights,
                             task_reps=self._task_reps_record(), train_state=train_state,
                             optimizer_state=optim, provenance=self._provenance(), extra_tensors=extra)
        return path

    def _trim_metrics(self) -> None:
        """Drop metric records written after the checkpoint being resumed (they will be redone)."""
        from ..atomic_io import read_jsonl, write_text_atomic
        path = self.out / "metrics.jsonl"
        if path.exists():
            kept = [r for r in read_jsonl(path) if r.get("env_steps", 0) <= self.env_steps]
            write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in kept))

    @classmethod
    def resume(cls, out_dir: str | Path, log=print, command=None, threads: int | None = None,
               total_env_steps: int | None = None) -> "Trainer":
        """Continue the run saved in out_dir/resume. total_env_steps raises the run's budget
        (run.total_env_steps) to train a finished or paused run further; nothing else of its
        config changes."""
        path = Path(out_dir) / "resume"
        c = ckpt.load_checkpoint(path)
        if c.train_state is None:
            raise ckpt.CheckpointError(f"{path}: train_state.json missing; not a resumable checkpoint")
        cfg = config_from_dict(c.config["train_config"])
        if threads:
            cfg.run.threads = threads      # a runtime setting; the run's results do not depend on it
        self = cls(cfg, out_dir, log=log, command=command)
        ckpt.load_weights_into(self.model, ckpt.weights_under(c.weights, "model"))
        ckpt.load_weights_into(self.learner.target, ckpt.weights_under(c.weights, "target"))
        if c.task_reps:
            self.task_reps = torch.tensor([c.task_reps[t]["z"] for t in cfg.run.source_tasks])
            self.forward_model = make_explainer(cfg)
            ckpt.load_weights_into(self.forward_model, ckpt.weights_under(c.weights, "explainer"))
        for name, opt in zip(self._td_optimizer_names(), self.learner.optimizers):
            if name not in c.optimizer_state:
                raise ckpt.CheckpointError(f"{path}: optimizer state {name!r} missing (expected "
                                           f"{', '.join(self._td_optimizer_names())})")
            opt.load_state_dict(c.optimizer_state[name])
        if self.learner.role_optimizer is not None:
            self.learner.role_optimizer.load_state_dict(c.optimizer_state["role"])
        ts = c.train_state
        for s in self.tasks:
            if f"task{s.index}_state" in c.extra_tensors:
                s.load_state_tensors(c.extra_tensors[f"task{s.index}_state"])
            if ts["buffers_saved"]:
                s.buffer.load_state_tensors(c.extra_tensors[f"task{s.index}_buffer"])
            s.env_steps = ts["task_env_steps"][s.index]
            s.recent_wins.extend(ts["recent_wins"][s.index])
        for key in ("env_steps", "iterations", "evaluations", "next_eval", "next_save", "wall_time",
                    "cpu_time", "last_eval"):
            setattr(self, key, ts[key])
        self.episodes = ts.get("episodes", 0)    # not recorded by the first checkpoints
        self.best = ts.get("best") or self.best   # runs saved before best/ existed start afresh
        if total_env_steps is not None:
            if total_env_steps <= self.env_steps:
                raise ValueError(f"--total {total_env_steps:,}: expected more env steps than the "
                                 f"{self.env_steps:,} that {path} already has")
            self.cfg.run.total_env_steps = total_env_steps
        self.learner.updates = ts["updates"]
        if "gradient_balance" in ts:       # absent from states of runs that never balanced
            self.learner.load_balance_state(ts["gradient_balance"])
        # resume states written before the history was kept know only their last process
        self.history = ts.get("history") or [
            {"command": c.provenance.get("command"), "git_commit": c.provenance.get("git_commit"),
             "git_dirty": c.provenance.get("git_dirty"), "to_env_steps": ts["env_steps"],
             "note": "earlier processes of this run were not recorded"}]
        self.segment["from_env_steps"] = self.env_steps
        ckpt.restore_rng_state(ts["rng"], self._generators())
        self._trim_metrics()
        log(f"resumed {path} at step {self.env_steps:,} (iteration {self.iterations})"
            + ("" if ts["buffers_saved"] else "; replay buffers were not saved and start empty"))
        return self
