"""The Rerun stream: a real replay of an untrained checkpoint is written to an .rrd, read back with
Rerun's own reader (rerun.chunk.RrdReader, rerun-sdk 0.41) and checked entity by entity."""
from __future__ import annotations

import socket
import subprocess
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from mcrr_core.replay.trace import Trace  # noqa: E402
from viz_app import rerun_stream as rs  # noqa: E402

TASK = "2s3z"
EPISODES = 2


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """Two greedy episodes of an untrained checkpoint on 2s3z, streamed to one .rrd file."""
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.replay.runner import replay_checkpoint

    threads = torch.get_num_threads()
    root = tmp_path_factory.mktemp("rerun")
    ck = save_untrained_checkpoint(root / "untrained", "mcrr", ("2s3z", "3s5z"), seed=0)
    torch.set_num_threads(1)          # Trainer.__init__ (inside save_untrained_checkpoint) sets 2
    rrd = root / "recordings" / "replay.rrd"
    sink, close = rs.make_rerun_sink(rrd=str(rrd))
    try:
        traces = replay_checkpoint(ck, TASK, episodes=EPISODES, seed=0, epsilon=0.0,
                                   out_dir=root / "recordings", sinks=[sink], log=lambda *_: None)
    finally:
        close()
    yield traces, rrd
    torch.set_num_threads(threads)


class Entity:
    """All rows of one entity in one recording, gathered over its chunks, sorted by step."""

    def __init__(self):
        self.steps: list[int] = []
        self.columns: dict[str, list] = defaultdict(list)
        self.static: dict[str, object] = {}

    def add(self, chunk) -> None:
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        if chunk.is_static:
            for n in names:
                value = batch.column(n).to_pylist()[-1]       # one row: a list of instances
                self.static[n] = value[0] if isinstance(value, list) and len(value) == 1 else value
            return
        steps = batch.column(rs.TIMELINE).to_pylist()
        self.steps += steps
        for n in names:
            self.columns[n] += list(zip(steps, batch.column(n).to_pylist()))

    def at(self, component: str) -> dict[int, object]:
        return dict(self.columns[component])


def read_rrd(path: Path) -> dict[str, dict[str, Entity]]:
    """recording id -> entity path (no leading "/") -> Entity."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")        # files without footer (the --save of a gRPC server)
        reader = RrdReader(path)
        out = {}
        for store in reader.recordings():
            ents: dict[str, Entity] = defaultdict(Entity)
            for chunk in reader.stream(store=store):
                ents[chunk.entity_path.lstrip("/")].add(chunk)
            out[store.recording_id] = dict(ents)
    return out


def blueprint_origins(path: Path) -> set[str]:
    reader = RrdReader(path)
    origins = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:space_origin" in batch.schema.names:
                for value in batch.column("ViewBlueprint:space_origin").to_pylist():
                    origins.update(value or [])
    return origins


def expected_paths(n_agents: int) -> list[str]:
    paths = [rs.ALLIES, rs.ENEMIES, rs.ATTACKS, rs.ROLE_EMBEDDING, rs.MIXER_ATTENTION, rs.MIXER_TOKENS,
             rs.REWARD, rs.Q_TOT, rs.RETURN, rs.RETURN_TO_GO, rs.CLUSTER_QUALITY, rs.INFO]
    for i in range(n_agents):
        paths += [rs.agent_attention_path(i), rs.agent_heads_path(i), rs.agent_entity_names_path(i),
                  rs.agent_q_path(i)]
    return paths


def tensor_values(value: dict) -> np.ndarray:
    """A row of TensorData read back from Arrow (a list of one struct) -> numpy array."""
    if isinstance(value, list):
        assert len(value) == 1
        value = value[0]
    buffer = value["buffer"]
    data = buffer[1] if isinstance(buffer, tuple) else buffer
    return np.asarray(data, np.float32).reshape([int(s) for s in value["shape"]])


# ----------------------------------------------------------------------------- palette

def test_palette_same_cluster_same_colour():
    labels = np.array([[0, 1, 2, 1, -1], [2, 2, 0, 1, -1]])
    colors = rs.cluster_colors(labels)
    assert colors.shape == (2, 5, 4) and colors.dtype == np.uint8
    for c in (0, 1, 2):
        got = colors[labels == c]
        assert (got == got[0]).all(), f"cluster {c} drawn in more than one colour"
        assert (got[0] == rs.PALETTE[c]).all()
    assert (colors[labels == -1] == rs.NO_CLUSTER_COLOR).all()
    # distinct clusters get distinct colours, none of them the enemies' red or the dead grey
    palette = {tuple(x) for x in rs.cluster_colors(np.arange(len(rs.PALETTE)))}
    assert len(palette) == len(rs.PALETTE)
    assert tuple(rs.ENEMY_COLOR) not in palette and tuple(rs.NO_CLUSTER_COLOR) not in palette
    # fixed mapping: independent of which other labels are present, and wraps past the palette
    assert (rs.cluster_colors([3])[0] == rs.cluster_colors([0, 1, 2, 3])[3]).all()
    assert (rs.cluster_colors([len(rs.PALETTE) + 1])[0] == rs.PALETTE[1]).all()


def test_tensor_column_matches_rerun_serialisation():
    x = np.random.default_rng(0).random((4, 3, 5)).astype(np.float32)
    col = rs.tensor_column(x, dim_names=["agent", "token"]).as_arrow_array()
    bars = rs.tensor_column(x[:, 0], kind="bar").as_arrow_array()
    assert len(col) == len(bars) == 4
    for t in range(4):
        official = rr.Tensor(x[t], dim_names=["agent", "token"]).as_component_batches()
        tensor = next(b for b in official if "Tensor:data" in str(b.component_descriptor()))
        assert col[t].values.equals(tensor.as_arrow_array())
        official = rr.BarChart(x[t, 0]).as_component_batches()
        bar = next(b for b in official if "BarChart:values" in str(b.component_descriptor()))
        assert bars[t].values.equals(bar.as_arrow_array())


# ----------------------------------------------------------------------------- the .rrd of a replay

def test_rrd_has_one_recording_per_episode_and_every_entity(replay):
    traces, rrd = replay
    recordings = read_rrd(rrd)
    assert sorted(recordings) == sorted(rs.recording_id(t) for t in traces)
    for trace in traces:
        ents = recordings[rs.recording_id(trace)]
        missing = [p for p in expected_paths(trace.n_agents) if p not in ents]
        assert not missing, f"entities missing from the .rrd: {missing}"


def test_step_timeline_one_row_per_step(replay):
    traces, rrd = replay
    recordings = read_rrd(rrd)
    for trace in traces:
        T, ents = trace.n_steps, recordings[rs.recording_id(trace)]
        assert T > 0
        # unit state rows: the state before every step and after the last one
        for path in (rs.ALLIES, rs.ENEMIES, rs.ATTACKS):
            assert sorted(ents[path].steps) == list(range(T + 1)), path
        # per-step rows
        per_step = [rs.ROLE_EMBEDDING, rs.MIXER_ATTENTION, rs.REWARD, rs.Q_TOT, rs.RETURN, rs.RETURN_TO_GO,
                    rs.CLUSTER_QUALITY]
        per_step += [f(i) for i in range(trace.n_agents) for f in (rs.agent_attention_path, rs.agent_heads_path,
                                                                    rs.agent_q_path)]
        for path in per_step:
            assert sorted(ents[path].steps) == list(range(T)), path


def test_units_are_the_living_units_with_labels_and_cluster_colours(replay):
    traces, rrd = replay
    recordings = read_rrd(rrd)
    trace = traces[0]
    ents = recordings[rs.recording_id(trace)]
    N = trace.n_agents
    alive = trace.unit_alive.astype(bool)
    pos = ents[rs.ALLIES].at("Points2D:positions")
    labels = ents[rs.ALLIES].at("Points2D:labels")
    colors = ents[rs.ALLIES].at("Points2D:colors")
    enemies = ents[rs.ENEMIES].at("Points2D:positions")
    height = trace.header["map"]["height"]
    for t in range(trace.n_steps + 1):
        assert len(pos[t]) == alive[t, :N].sum() and len(labels[t]) == len(pos[t])
        assert len(enemies[t]) == alive[t, N:].sum()
        living = np.flatnonzero(alive[t, :N])
        if len(living):
            u = living[0]
            assert labels[t][0].startswith(f"{trace.header['unit_names'][u]} hp {trace.unit_hp[t, u]:.0f}")
            assert np.allclose(pos[t][0], [trace.unit_pos[t, u, 0], height - trace.unit_pos[t, u, 1]], atol=1e-4)
    # Rerun stores a colour as one packed 0xRRGGBBAA; same cluster -> same colour on the map
    t = 0
    clusters = trace.cluster_step[t][alive[t, :N]]
    packed = [int.from_bytes(bytes(rs.cluster_colors([c])[0]), "big") for c in clusters]
    assert colors[t] == packed


def test_attack_arrows_match_unit_targets(replay):
    traces, rrd = replay
    recordings = read_rrd(rrd)
    n_arrows = 0
    for trace in traces:
        ents = recordings[rs.recording_id(trace)]
        origins = ents[rs.ATTACKS].at("Arrows2D:origins")
        vectors = ents[rs.ATTACKS].at("Arrows2D:vectors")
        expected = ((trace.unit_target >= 0) & trace.unit_alive.astype(bool)).sum(axis=1)
        got = np.array([len(origins.get(t) or []) for t in range(trace.n_steps + 1)])
        assert (got == expected).all(), "arrows per step differ from the trace's unit_target"
        n_arrows += int(got.sum())
        # one step with arrows: each arrow ends on its target
        steps = np.flatnonzero(expected)
        if len(steps):
            t = int(steps[0])
            height = trace.header["map"]["height"]
            attackers = np.flatnonzero((trace.unit_target[t] >= 0) & trace.unit_alive[t].astype(bool))
            for k, u in enumerate(attackers):
                v = trace.unit_target[t, u]
                end = np.add(origins[t][k], vectors[t][k])
                assert np.allclose(end, [trace.unit_pos[t, v, 0], height - trace.unit_pos[t, v, 1]], atol=1e-3)
    assert n_arrows > 0, "no attack in the replay: the arrow check tested nothing"


def test_attention_q_and_scalars_carry_the_trace_values(replay):
    traces, rrd = replay
    trace = traces[0]
    ents = read_rrd(rrd)[rs.recording_id(trace)]
    T, N = trace.n_steps, trace.n_agents
    t = T // 2
    mixer = tensor_values(ents[rs.MIXER_ATTENTION].at("Tensor:data")[t])
    assert mixer.shape == trace.mixer_attention[t].shape
    assert np.allclose(mixer, trace.mixer_attention[t])
    heads = tensor_values(ents[rs.agent_heads_path(1)].at("Tensor:data")[t])
    assert np.allclose(heads, trace.entity_attention[t, 1])
    bars = tensor_values(ents[rs.agent_attention_path(1)].at("BarChart:values")[t])
    assert np.allclose(bars, trace.entity_attention[t, 1].mean(axis=0), atol=1e-6)
    reward = ents[rs.REWARD].at("Scalars:scalars")
    assert np.allclose([reward[k][0] for k in range(T)], trace.reward)
    q_tot = ents[rs.Q_TOT].at("Scalars:scalars")
    assert np.allclose([q_tot[k][0] for k in range(T)], trace.q_tot, atol=1e-5)
    to_go = ents[rs.RETURN_TO_GO].at("Scalars:scalars")
    assert np.allclose([to_go[k][0] for k in range(T)], trace.return_to_go(), atol=1e-5)
    q0 = ents[rs.agent_q_path(0)].at("Scalars:scalars")
    alive0 = trace.unit_alive[:T, 0].astype(bool)
    got = np.array([q0[k][0] for k in range(T)], np.float64)
    assert np.allclose(got[alive0], trace.q_chosen[alive0, 0], atol=1e-5)
    assert np.isnan(got[~alive0]).all()
    emb = ents[rs.ROLE_EMBEDDING].at("Points2D:positions")
    assert all(len(emb[k]) == trace.unit_alive[k, :N].sum() for k in range(T))
    # entity names next to the bars, and the episode header as text
    names = ents[rs.agent_entity_names_path(1)].static["TextDocument:text"]
    assert all(n in names for n in trace.header["entity_names"][1])
    info = ents[rs.INFO].static["TextDocument:text"]
    assert TASK in info and trace.header["checkpoint"] in info and f"{trace.header['return']:.3f}" in info


def test_blueprint_is_in_the_file(replay):
    traces, rrd = replay
    origins = blueprint_origins(rrd)
    assert {"/map", "/roles", "/q", "/episode", f"/{rs.MIXER_ATTENTION}"} <= origins
    assert {f"/{rs.agent_attention_path(i)}" for i in range(traces[0].n_agents)} <= origins


def test_role_embedding_falls_back_to_e_without_a_role_encoder(replay):
    traces, _ = replay
    trace = traces[0]
    no_role = Trace(header=dict(trace.header), arrays=dict(trace.arrays, role=trace.role[..., :0]))
    assert rs.role_source(no_role) == "embedding"
    rec = rr.RecordingStream("mcrr-test", recording_id="no-role")
    rec.memory_recording()
    ratio = rs.log_role_embedding(no_role, rec)
    assert ratio.shape == (2,) and 0 < ratio.sum() <= 1 + 1e-6


# ----------------------------------------------------------------------------- live modes

def test_sink_needs_a_destination():
    with pytest.raises(ValueError):
        rs.make_rerun_sink()


def test_spawn_without_viewer_binary_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(rs, "find_rerun_binary", lambda: None)
    with pytest.raises(rs.RerunSinkError, match="pip install rerun-sdk"):
        rs.make_rerun_sink(spawn=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, proc: subprocess.Popen | None, deadline: float) -> None:
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            if time.time() > deadline or (proc is not None and proc.poll() is not None):
                pytest.fail("the Rerun gRPC server did not start")
            time.sleep(0.1)


def _wait_for_episode(saved: Path, trace, deadline: float) -> list[int]:
    """Rows of map/units/allies that reached the server's --save file (polled until complete)."""
    rows: list[int] = []
    while time.time() < deadline:
        if saved.exists() and saved.stat().st_size > 0:
            try:
                ents = read_rrd(saved).get(rs.recording_id(trace), {})
                rows = sorted(ents[rs.ALLIES].steps) if rs.ALLIES in ents else []
            except (RuntimeError, ValueError):
                rows = []
            if rows == list(range(trace.n_steps + 1)):
                break
        time.sleep(0.2)
    return rows


def test_connect_streams_to_a_grpc_server(replay, tmp_path):
    """--connect: a headless `rerun --serve-grpc ... --save FILE` receives the whole episode."""
    exe = rs.find_rerun_binary()
    if exe is None:
        pytest.skip("no rerun binary")
    trace = replay[0][0]
    port, saved = _free_port(), tmp_path / "received.rrd"
    server = subprocess.Popen([exe, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 30
        _wait_for_port(port, server, deadline)
        sink, close = rs.make_rerun_sink(connect=f"rerun+http://127.0.0.1:{port}/proxy")
        sink(trace)
        close()
        assert _wait_for_episode(saved, trace, deadline) == list(range(trace.n_steps + 1))
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()


def test_spawn_starts_the_viewer_binary_and_streams_to_it(replay, tmp_path, monkeypatch):
    """--spawn: Rerun's own spawn() runs the viewer binary on the port and the episode reaches it.
    The "viewer" here is a wrapper that runs the real binary as a headless gRPC server saving to
    a file (no display needed)."""
    exe = rs.find_rerun_binary()
    if exe is None:
        pytest.skip("no rerun binary")
    trace = replay[0][0]
    port, saved, pidfile = _free_port(), tmp_path / "spawned.rrd", tmp_path / "viewer.pid"
    wrapper = tmp_path / "rerun"
    wrapper.write_text(f"#!/bin/sh\necho $$ > '{pidfile}'\n"
                       f"exec '{exe}' --serve-grpc --bind 127.0.0.1 --save '{saved}' \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setattr(rs, "find_rerun_binary", lambda: str(wrapper))
    try:
        sink, close = rs.make_rerun_sink(spawn=True, spawn_port=port)
        deadline = time.time() + 30
        _wait_for_port(port, None, deadline)
        sink(trace)
        close()
        assert _wait_for_episode(saved, trace, deadline) == list(range(trace.n_steps + 1))
    finally:
        if pidfile.exists():
            import os
            import signal
            try:
                os.kill(int(pidfile.read_text().strip()), signal.SIGTERM)
            except (ProcessLookupError, ValueError):
                pass
