"""Time series: Q of each agent's chosen action (one colour and name per agent), the episode's
values (Q_tot, the discounted return to go it estimates, the return so far) and its per-step
quantities (reward, the silhouette of the step's clusters), in separate charts since values
run to ~20 while per-step quantities stay in [0, 1]."""

from __future__ import annotations

import numpy as np
import rerun as rr

from mcrr_core.replay.trace import Trace

from .. import palette
from .columns import steps
from .paths import CLUSTER_QUALITY, Q_TOT, RETURN, RETURN_TO_GO, REWARD, agent_q_path

VALUE_COLOURS = {Q_TOT: "#f0b429", RETURN_TO_GO: "#4cc9f0", RETURN: "#e6edf3"}
PER_STEP_COLOURS = {REWARD: "#06d6a0", CLUSTER_QUALITY: "#b388ff"}


def _series(rec: rr.RecordingStream, path: str, name: str, colour: str, values, T: int, width: float = 2.0) -> None:
    rec.log(path, rr.SeriesLines(names=[name], colors=[palette.rgba(colour)], widths=[width]), static=True)
    rec.send_columns(path, indexes=steps(T), columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))


def log_q(trace: Trace, rec: rr.RecordingStream) -> None:
    """q/agent_<i>: Q of the chosen action, T rows (NaN while the agent is dead), agent i's colour."""
    T, N = trace.n_steps, trace.n_agents
    alive = trace.unit_alive[:T, :N].astype(bool)
    q = np.where(alive, trace.q_chosen, np.nan).astype(np.float64)
    for i in range(N):
        _series(rec, agent_q_path(i), f"a{i}", palette.agent_hex(i), q[:, i], T, width=1.5)


def log_episode_series(trace: Trace, rec: rr.RecordingStream) -> None:
    """episode/values/{q_tot, return_to_go, return} and episode/per_step/{reward, cluster_quality},
    T rows each (return_to_go only for traces whose header has gamma)."""
    T = trace.n_steps
    values = {Q_TOT: ("Q_tot", trace.q_tot), RETURN: ("return so far", np.cumsum(trace.reward))}
    to_go = trace.return_to_go()
    if to_go is not None:
        values[RETURN_TO_GO] = ("discounted return to go", to_go)
    for path, (name, v) in values.items():
        _series(rec, path, name, VALUE_COLOURS[path], v, T)
    per_step = {REWARD: ("reward", trace.reward), CLUSTER_QUALITY: ("cluster silhouette", trace.cluster_quality)}
    for path, (name, v) in per_step.items():
        _series(rec, path, name, PER_STEP_COLOURS[path], v, T)
