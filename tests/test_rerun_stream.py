"""The Rerun stream: a real replay of an untrained checkpoint is written to an .rrd, read back with
Rerun's own reader (rerun.chunk.RrdReader, rerun-sdk 0.47) and checked entity by entity; the
views' pieces (labels, bounds, blanked rows, the shared palette and projection) on hand-made and
synthetic traces."""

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
from viz_app import palette  # noqa: E402
from viz_app import rerun_stream as rs  # noqa: E402
from viz_app.rerun_views import attention_view, map_view, role_view  # noqa: E402
from viz_app.rerun_views import columns as rs_columns  # noqa: E402
from viz_app.rerun_views import paths as P  # noqa: E402
from viz_app.rerun_views.role_names import EpisodeRoles  # noqa: E402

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
    torch.set_num_threads(1)  # Trainer.__init__ (inside save_untrained_checkpoint) sets 2
    rrd = root / "recordings" / "replay.rrd"
    sink, close = rs.make_rerun_sink(rrd=str(rrd))
    try:
        traces = replay_checkpoint(
            ck,
            TASK,
            episodes=EPISODES,
            seed=0,
            epsilon=0.0,
            out_dir=root / "recordings",
            sinks=[sink],
            log=lambda *_: None,
        )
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
        names = [n for n in batch.schema.names if n != P.TIMELINE and not n.startswith("rerun.controls")]
        if chunk.is_static:
            for n in names:
                value = batch.column(n).to_pylist()[-1]  # one row: a list of instances
                self.static[n] = value[0] if isinstance(value, list) and len(value) == 1 else value
            return
        steps = batch.column(P.TIMELINE).to_pylist()
        self.steps += steps
        for n in names:
            self.columns[n] += list(zip(steps, batch.column(n).to_pylist()))

    def at(self, component: str) -> dict[int, object]:
        return dict(self.columns[component])


def read_rrd(path: Path) -> dict[str, dict[str, Entity]]:
    """recording id -> entity path (no leading "/") -> Entity."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # files without footer (the --save of a gRPC server)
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
    paths = [
        P.BORDER,
        P.ALLIES,
        P.ENEMIES,
        P.ATTACKS,
        P.ROLE_POINTS,
        P.ROLE_TRAIL,
        P.ROLE_NAMES,
        P.ROLE_CAPTION,
        P.ROLE_PROFILES,
        P.MIXER_ATTENTION,
        P.MIXER_TOKENS,
        P.REWARD,
        P.Q_TOT,
        P.RETURN,
        P.RETURN_TO_GO,
        P.CLUSTER_QUALITY,
        P.INFO,
    ]
    for i in range(n_agents):
        paths += [
            P.agent_map_attention_path(i),
            P.agent_attention_path(i),
            P.agent_status_path(i),
            P.agent_heads_path(i),
            P.agent_q_path(i),
        ]
    return paths


def tensor_values(value: dict) -> np.ndarray:
    """A row of TensorData read back from Arrow (a list of one struct) -> numpy array."""
    if isinstance(value, list):
        assert len(value) == 1
        value = value[0]
    buffer = value["buffer"]
    data = buffer[1] if isinstance(buffer, tuple) else buffer
    return np.asarray(data, np.float32).reshape([int(s) for s in value["shape"]])


# ----------------------------------------------------------------------------- palette and projection


def test_cluster_colours_are_fixed_distinct_and_not_the_enemy_red():
    labels = np.array([[0, 1, 2, 1, -1], [2, 2, 0, 1, -1]])
    colors = palette.cluster_rgba(labels)
    assert colors.shape == (2, 5, 4) and colors.dtype == np.uint8
    for c in (0, 1, 2):
        got = colors[labels == c]
        assert (got == palette.rgba(palette.CLUSTER[c])).all(), f"cluster {c} drawn in more than one colour"
    assert (colors[labels == -1] == palette.rgba(palette.NO_CLUSTER)).all()
    distinct = {tuple(x) for x in palette.cluster_rgba(np.arange(len(palette.CLUSTER)))}
    assert len(distinct) == len(palette.CLUSTER)
    assert (
        tuple(palette.rgba(palette.ENEMY)) not in distinct and tuple(palette.rgba(palette.NO_CLUSTER)) not in distinct
    )
    # a fixed mapping: independent of which other labels are present, and it wraps past the palette
    assert (palette.cluster_rgba([3])[0] == palette.cluster_rgba([0, 1, 2, 3])[3]).all()
    assert (palette.cluster_rgba([len(palette.CLUSTER) + 1])[0] == palette.rgba(palette.CLUSTER[1])).all()
    # one colour per agent on the largest maps (the Q chart of MMM2 has 10 agents)
    assert len({tuple(x) for x in palette.agent_rgba(np.arange(16))}) == 16


def test_dashboard_and_rerun_use_one_palette(replay):
    """The colour Rerun writes for an ally of cluster c is the dashboard's colour of cluster c."""
    from viz_app.dashboard import theme

    assert theme.CLUSTER == list(palette.CLUSTER) and theme.AGENTS == list(palette.AGENTS)
    assert theme.ENEMY_EDGE == palette.ENEMY and theme.HEAL == palette.HEAL and theme.DEAD == palette.DEAD
    traces, rrd = replay
    trace = traces[0]
    ents = read_rrd(rrd)[rs.recording_id(trace)]
    colors = ents[P.ALLIES].at("Points2D:colors")
    alive = trace.unit_alive.astype(bool)
    t = 0
    clusters = trace.cluster_step[t][alive[t, : trace.n_agents]]
    # Rerun stores a colour as one packed 0xRRGGBBAA
    dashboard = [int(theme.CLUSTER[c % len(theme.CLUSTER)][1:] + "ff", 16) for c in clusters]
    assert colors[t] == dashboard
    q_colour = ents[P.agent_q_path(1)].static["SeriesLines:colors"]
    assert q_colour == int(theme.AGENTS[1][1:] + "ff", 16)


def test_pca_recovers_a_planted_axis_and_the_dashboard_uses_it():
    rng = np.random.default_rng(0)
    axis = np.array([3.0, 4.0, 0.0, 0.0]) / 5.0
    x = rng.normal(size=(400, 1)) * 5.0 * axis + rng.normal(size=(400, 4)) * 0.1 + 7.0
    from viz_app.projection import pca_2d

    pts, ratio = pca_2d(x)
    assert ratio[0] > 0.95 and ratio.sum() <= 1.0 + 1e-6
    # the first coordinate is the projection on the planted axis (largest loading positive: +)
    expected = (x - x.mean(axis=0)) @ axis
    assert np.allclose(pts[:, 0], expected, atol=0.05)
    # a mask fits on some rows and projects all of them
    mask = np.arange(400) < 200
    pts_m, _ = pca_2d(x, mask)
    assert np.allclose(pts_m[:200].mean(axis=0), 0.0, atol=1e-5) and pts_m.shape == (400, 2)
    assert np.array_equal(pca_2d(x)[0], pts)  # deterministic
    from viz_app.dashboard.projections import fit_2d

    assert np.allclose(fit_2d(x, "pca"), pts, atol=1e-5)
    assert np.allclose(pca_2d(x[:, :1])[0][:, 1], 0.0) and pca_2d(x[:, :0])[0].shape == (400, 2)


# ----------------------------------------------------------------------------- labels, bounds, blanked rows


def _small_trace():
    """Synthetic MMM battle (10 v 10), 30 steps: agents 5 and 6 die at step 10, agent 9 at 11."""
    from viz_app.synthetic_traces import make_trace

    return make_trace(n_steps=30, seed=0)


def test_unit_labels_are_short_and_the_details_are_complete():
    trace = _small_trace()
    N = trace.n_agents
    labels = map_view.unit_labels(trace)
    c = int(trace.cluster_step[0, 3])
    assert labels[0, 3] == f"a3 r{c}"
    assert labels[0, N + 5] == "e5"
    details = map_view.unit_details(trace, EpisodeRoles(names={c: "tank"}))
    hp, hp_max = trace.unit_hp[0, 3], trace.unit_hp_max[3]
    assert details[0, 3].startswith(f"ally 3 (marine) hp {hp:.0f}/{hp_max:.0f} role {c} (tank)")
    t, u = np.argwhere(trace.unit_target[:, :N] >= N)[0]
    v = trace.unit_target[t, u]
    assert details[t, u].endswith(f"attacks {trace.header['unit_names'][v]}")
    # an agent with no cluster label (dead) has no role tag
    dead_t = int(np.flatnonzero(trace.cluster_step[:, 5] < 0)[0])
    assert labels[dead_t, 5] == "a5"


def test_padded_bounds_by_hand():
    pts = np.array([[1.0, 2.0], [5.0, 3.0], [np.nan, 0.0]])
    assert map_view.padded_bounds(pts, 1.0) == (0.0, 6.0, 1.0, 4.0)
    # an axis narrower than min_span is widened around its centre
    assert map_view.padded_bounds(pts, 0.0, min_span=4.0) == (1.0, 5.0, 0.5, 4.5)


def test_map_and_role_bounds_hold_every_living_unit_over_the_episode():
    trace = _small_trace()
    x0, x1, y0, y1 = map_view.map_bounds(trace)
    pos = map_view.draw_pos(trace)[trace.unit_alive.astype(bool)]
    r = float(map_view.unit_radii(trace).max())
    assert pos[:, 0].min() - x0 == pytest.approx(map_view.MAP_MARGIN + r, abs=1e-4)
    assert x1 - pos[:, 0].max() == pytest.approx(map_view.MAP_MARGIN + r, abs=1e-4)
    assert (pos[:, 1] > y0).all() and (pos[:, 1] < y1).all()
    proj = role_view.project_roles(trace)
    pts = proj.points[proj.alive]
    bx0, bx1, by0, by1 = proj.bounds
    assert (pts[:, 0] > bx0).all() and (pts[:, 0] < bx1).all() and (pts[:, 1] > by0).all() and (pts[:, 1] < by1).all()
    span = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
    assert pts[:, 0].min() - bx0 == pytest.approx(role_view.MARGIN_FRACTION * span, rel=1e-4)


def test_mixer_rows_of_dead_agents_are_blanked_and_the_range_is_the_living_ones():
    trace = _small_trace()
    T, N = trace.n_steps, trace.n_agents
    rows = attention_view.mixer_rows(trace)
    alive = trace.unit_alive[:T, :N].astype(bool)
    assert (rows[~alive] == 0).all() and not np.isnan(rows).any()
    assert np.array_equal(rows[alive], trace.mixer_attention[alive])
    lo, hi = attention_view.mixer_value_range(trace)
    tokens = np.concatenate([np.ones((T, 1), bool), trace.unit_alive[:T].astype(bool)], axis=1)
    valid = alive[:, :, None] & tokens[:, None, :]
    assert (lo, hi) == (float(trace.mixer_attention[valid].min()), float(trace.mixer_attention[valid].max()))
    # planted: one huge weight in a dead agent's row does not stretch the range
    arrays = dict(trace.arrays, mixer_attention=trace.mixer_attention.copy())
    t_dead, i_dead = np.argwhere(~alive)[0]
    arrays["mixer_attention"][t_dead, i_dead, 0] = 50.0
    planted = Trace(header=dict(trace.header), arrays=arrays)
    assert attention_view.mixer_value_range(planted) == (lo, hi)


def test_the_mixer_gives_dead_agents_no_weight():
    """Q_tot does not depend on a dead agent's Q or role: its w1 is zero and it is left out of the
    pooled mean (so its mixer-attention row feeds nothing, and the view blanks it)."""
    import torch

    from mcrr_core.env import layout
    from mcrr_core.nets.mixer import RoleMixer

    torch.manual_seed(0)
    B, N, M, R = 6, 4, 3, 8
    mixer = RoleMixer(role_dim=R, embed=16)
    inp = dict(
        q_chosen=torch.randn(B, N),
        state_env=torch.randn(B, layout.STATE_ENV_DIM),
        state_ally=torch.randn(B, N, layout.STATE_ENTITY_DIM),
        state_enemy=torch.randn(B, M, layout.STATE_ENTITY_DIM),
        ally_alive=torch.tensor([True, False, True, True]).expand(B, N).clone(),
        enemy_alive=torch.ones(B, M, dtype=torch.bool),
        role=torch.randn(B, N, R),
    )
    q_tot, attn = mixer(**inp)
    other = dict(inp, q_chosen=inp["q_chosen"].clone(), role=inp["role"].clone())
    other["q_chosen"][:, 1] += 100.0
    other["role"][:, 1] = torch.randn(B, R) * 10
    q_other, attn_other = mixer(**other)
    torch.testing.assert_close(q_other, q_tot)
    assert not torch.allclose(attn_other[:, 1], attn[:, 1])  # the dead agent's row moved, Q_tot did not
    live = dict(inp, q_chosen=inp["q_chosen"].clone())
    live["q_chosen"][:, 0] += 100.0
    assert (mixer(**live)[0] > q_tot).all()  # a living agent's Q does enter


def test_attention_bars_lines_and_dead_mark():
    trace = _small_trace()
    T, _N = trace.n_steps, trace.n_agents
    i = 5  # dies at step 10
    centers, half, colors, labels, lengths = attention_view.attention_bars(trace, i)
    alive = trace.unit_alive[:T, i].astype(bool)
    E = trace.entity_attention.shape[-1]
    assert list(lengths) == [E if a else 0 for a in alive]
    w = trace.entity_attention[0, i].mean(axis=0)
    assert np.allclose(2 * half[:E, 0], w, atol=1e-6) and np.allclose(centers[:E, 1], -np.arange(E))
    enemy = attention_view.entity_is_enemy(trace, i)
    assert (colors[:E][enemy] == palette.rgba(palette.ENEMY)).all()
    assert (colors[:E][~enemy] == palette.rgba(palette.ALLY)).all()
    assert labels[0] == f"a0 marauder {w[0]:.2f}" and labels[E - 1].startswith("e9 medivac")
    assert attention_view.death_step(trace, i) == int(np.flatnonzero(~alive)[0])
    # the lines on the map: from the agent to each entity it attends to (weight >= the minimum)
    strips, radii, _, n_lines = map_view.attention_lines(trace, 0)
    w0 = trace.entity_attention[:, 0].mean(axis=1)
    assert list(n_lines) == list((w0 >= map_view.ATTENTION_MIN).sum(axis=1) * trace.unit_alive[:T, 0])
    units = map_view.entity_units(trace)[0]
    pos = map_view.draw_pos(trace)
    j = int(np.flatnonzero(w0[0] >= map_view.ATTENTION_MIN)[0])
    assert np.allclose(strips[0], [pos[0, 0], pos[0, units[j]]])
    assert np.all(np.diff(radii[: n_lines[0]][np.argsort(w0[0][w0[0] >= map_view.ATTENTION_MIN])]) >= 0)


def test_role_caption_says_what_is_clustered_and_projected():
    trace = _small_trace()
    proj = role_view.project_roles(trace)
    text = role_view.role_caption_markdown(trace, proj)
    assert "k-means k=3 on e" in text and "PCA of z" in text
    old = Trace(header={k: v for k, v in trace.header.items() if k != "cluster_on"}, arrays=trace.arrays)
    assert "on e (`embedding`)" in role_view.role_caption_markdown(old, proj)
    no_role = Trace(header=dict(trace.header), arrays=dict(trace.arrays, role=trace.role[..., :0]))
    assert "PCA of e" in role_view.role_caption_markdown(no_role, role_view.project_roles(no_role))


def test_role_names_come_from_the_role_profiles_and_sit_at_their_clusters():
    from mcrr_core.roles import profile_recording, role_table_markdown
    from viz_app.rerun_views.role_names import episode_roles

    trace = _small_trace()
    roles = episode_roles(trace)
    profiles = profile_recording(trace)
    assert roles.names == {p.cluster: p.name for p in profiles.clusters if p.name}
    assert roles.table_markdown == role_table_markdown(profiles)
    proj = role_view.project_roles(trace)
    pos, ids, labels, lengths = role_view.cluster_name_points(trace, proj, roles)
    t = 0
    members = trace.cluster_step[t][proj.alive[t]]
    assert lengths[0] == len(set(members.tolist()))
    c = int(ids[0])
    assert labels[0] == f"r{c} {roles.names[c]}" if c in roles.names else labels[0] == f"r{c}"
    assert np.allclose(pos[0], proj.points[t][proj.alive[t] & (trace.cluster_step[t] == c)].mean(axis=0))
    details = map_view.unit_details(trace, roles)
    i = int(np.flatnonzero(trace.cluster_step[0] == c)[0])
    if c in roles.names:
        assert f"role {c} ({roles.names[c]})" in details[0, i]


def test_strips_column_matches_rerun_serialisation():
    x = np.random.default_rng(1).random((5, 2, 2)).astype(np.float32)
    col = rs_columns.strips_column(x).partition([2, 0, 3]).as_arrow_array()
    official = next(
        b
        for b in rr.LineStrips2D(list(x)).as_component_batches()
        if "LineStrips2D:strips" in str(b.component_descriptor())
    ).as_arrow_array()
    assert len(col) == 3 and col[0].values.equals(official[:2]) and col[2].values.equals(official[2:])


def test_tensor_column_matches_rerun_serialisation():
    x = np.random.default_rng(0).random((4, 3, 5)).astype(np.float32)
    col = rs_columns.tensor_column(x, dim_names=["agent", "token"]).as_arrow_array()
    bars = rs_columns.tensor_column(x[:, 0], kind="bar").as_arrow_array()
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
        for path in (P.ALLIES, P.ENEMIES, P.ATTACKS):  # the state before every step and after the last
            assert sorted(ents[path].steps) == list(range(T + 1)), path
        per_step = [
            P.ROLE_POINTS,
            P.ROLE_TRAIL,
            P.MIXER_ATTENTION,
            P.REWARD,
            P.Q_TOT,
            P.RETURN,
            P.RETURN_TO_GO,
            P.CLUSTER_QUALITY,
        ]
        per_step += [
            f(i)
            for i in range(trace.n_agents)
            for f in (
                P.agent_attention_path,
                P.agent_heads_path,
                P.agent_q_path,
                P.agent_map_attention_path,
                P.agent_status_path,
            )
        ]
        for path in per_step:
            assert sorted(ents[path].steps) == list(range(T)), path


def test_units_are_the_living_units_with_short_labels_and_full_details(replay):
    traces, rrd = replay
    trace = traces[0]
    ents = read_rrd(rrd)[rs.recording_id(trace)]
    N = trace.n_agents
    alive = trace.unit_alive.astype(bool)
    pos = ents[P.ALLIES].at("Points2D:positions")
    labels = ents[P.ALLIES].at("Points2D:labels")
    details = ents[P.ALLIES].at("unit")
    enemies = ents[P.ENEMIES].at("Points2D:labels")
    height = trace.header["map"]["height"]
    for t in range(trace.n_steps + 1):
        assert len(pos[t]) == alive[t, :N].sum() and len(labels[t]) == len(pos[t]) == len(details[t])
        assert len(enemies.get(t) or []) == alive[t, N:].sum()
        living = np.flatnonzero(alive[t, :N])
        if len(living):
            u = living[0]
            assert labels[t][0].split()[0] == f"a{u}" and len(labels[t][0]) <= 24
            assert details[t][0].startswith(f"{trace.header['unit_names'][u]} hp {trace.unit_hp[t, u]:.0f}/")
            assert np.allclose(pos[t][0], [trace.unit_pos[t, u, 0], height - trace.unit_pos[t, u, 1]], atol=1e-4)
        living_e = np.flatnonzero(alive[t, N:])
        if len(living_e):
            assert enemies[t][0] == f"e{living_e[0]}"
    border = ents[P.BORDER].static["LineStrips2D:strips"]
    w = trace.header["map"]["width"]
    assert np.allclose(
        np.asarray(border, np.float32).reshape(-1, 2), [(0, 0), (w, 0), (w, height), (0, height), (0, 0)]
    )


def test_attack_arrows_match_unit_targets(replay):
    traces, rrd = replay
    recordings = read_rrd(rrd)
    n_arrows = 0
    for trace in traces:
        ents = recordings[rs.recording_id(trace)]
        origins = ents[P.ATTACKS].at("Arrows2D:origins")
        vectors = ents[P.ATTACKS].at("Arrows2D:vectors")
        expected = ((trace.unit_target >= 0) & trace.unit_alive.astype(bool)).sum(axis=1)
        got = np.array([len(origins.get(t) or []) for t in range(trace.n_steps + 1)])
        assert (got == expected).all(), "arrows per step differ from the trace's unit_target"
        n_arrows += int(got.sum())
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
    mixer = tensor_values(ents[P.MIXER_ATTENTION].at("Tensor:data")[t])
    assert mixer.shape == trace.mixer_attention[t].shape
    alive_t = trace.unit_alive[t, :N].astype(bool)
    assert np.allclose(mixer[alive_t], trace.mixer_attention[t][alive_t]) and (mixer[~alive_t] == 0).all()
    lo, hi = attention_view.mixer_value_range(trace)
    assert np.allclose(ents[P.MIXER_ATTENTION].static["Tensor:value_range"], [lo, hi])
    heads = tensor_values(ents[P.agent_heads_path(1)].at("Tensor:data")[t])
    if trace.unit_alive[t, 1]:
        assert np.allclose(heads, trace.entity_attention[t, 1])
    half = ents[P.agent_attention_path(1)].at("Boxes2D:half_sizes")
    if trace.unit_alive[t, 1]:
        assert np.allclose(2 * np.asarray(half[t])[:, 0], trace.entity_attention[t, 1].mean(axis=0), atol=1e-6)
    reward = ents[P.REWARD].at("Scalars:scalars")
    assert np.allclose([reward[k][0] for k in range(T)], trace.reward)
    q_tot = ents[P.Q_TOT].at("Scalars:scalars")
    assert np.allclose([q_tot[k][0] for k in range(T)], trace.q_tot, atol=1e-5)
    to_go = ents[P.RETURN_TO_GO].at("Scalars:scalars")
    assert np.allclose([to_go[k][0] for k in range(T)], trace.return_to_go(), atol=1e-5)
    q0 = ents[P.agent_q_path(0)].at("Scalars:scalars")
    alive0 = trace.unit_alive[:T, 0].astype(bool)
    got = np.array([q0[k][0] for k in range(T)], np.float64)
    assert np.allclose(got[alive0], trace.q_chosen[alive0, 0], atol=1e-5)
    assert np.isnan(got[~alive0]).all()
    names = [ents[P.agent_q_path(i)].static["SeriesLines:names"] for i in range(N)]
    assert names == [f"a{i}" for i in range(N)]
    emb = ents[P.ROLE_POINTS].at("Points2D:positions")
    assert all(len(emb[k]) == trace.unit_alive[k, :N].sum() for k in range(T))
    info = ents[P.INFO].static["TextDocument:text"]
    assert TASK in info and trace.header["checkpoint"] in info and f"{trace.header['return']:.3f}" in info
    caption = ents[P.ROLE_CAPTION].static["TextDocument:text"]
    assert "k-means" in caption and "PCA of z" in caption


def test_a_dead_agent_is_marked_in_its_attention_view(replay):
    traces, rrd = replay
    for trace in traces:
        ents = read_rrd(rrd)[rs.recording_id(trace)]
        T = trace.n_steps
        for i in range(trace.n_agents):
            dead = ~trace.unit_alive[:T, i].astype(bool)
            marks = ents[P.agent_status_path(i)].at("Points2D:labels")
            assert [len(marks.get(t) or []) for t in range(T)] == list(dead.astype(int)), i
            if dead.any():
                t = int(np.flatnonzero(dead)[0])
                assert marks[t] == [f"a{i} is dead (from step {t})"]
                return
    pytest.fail("no agent died in the replay: the dead-mark check tested nothing")


def test_blueprint_is_in_the_file(replay):
    traces, rrd = replay
    origins = blueprint_origins(rrd)
    assert {
        "/map",
        "/roles",
        "/q",
        f"/{P.VALUES}",
        f"/{P.PER_STEP}",
        f"/{P.MIXER_ATTENTION}",
        f"/{P.ROLE_CAPTION}",
    } <= origins
    assert {f"/{P.agent_attention_root(i)}" for i in range(traces[0].n_agents)} <= origins


def test_role_view_falls_back_to_e_without_a_role_encoder(replay):
    traces, _ = replay
    trace = traces[0]
    no_role = Trace(header=dict(trace.header), arrays=dict(trace.arrays, role=trace.role[..., :0]))
    assert role_view.role_source(no_role) == "embedding"
    rec = rr.RecordingStream("mcrr-test", recording_id="no-role")
    rec.memory_recording()
    proj = role_view.log_role_view(no_role, rec)
    assert proj.ratio.shape == (2,) and 0 < proj.ratio.sum() <= 1 + 1e-6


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
                rows = sorted(ents[P.ALLIES].steps) if P.ALLIES in ents else []
            except (RuntimeError, ValueError):
                rows = []
            if rows == list(range(trace.n_steps + 1)):
                break
        time.sleep(0.2)
    return rows


def test_connect_streams_to_a_grpc_server(replay, tmp_path):
    """--connect: a headless `rerun --serve-relay ... --save FILE` receives the whole episode."""
    exe = rs.find_rerun_binary()
    if exe is None:
        pytest.skip("no rerun binary")
    trace = replay[0][0]
    port, saved = _free_port(), tmp_path / "received.rrd"
    server = subprocess.Popen(
        [exe, "--serve-relay", "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 30
        _wait_for_port(port, server, deadline)
        sink, close = rs.make_rerun_sink(connect=f"rerun+http://127.0.0.1:{port}/relay")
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
    wrapper.write_text(
        f"#!/bin/sh\necho $$ > '{pidfile}'\nexec '{exe}' --serve-relay --bind 127.0.0.1 --save '{saved}' \"$@\"\n"
    )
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


def test_connect_to_nothing_is_a_one_line_error():
    port = _free_port()
    with pytest.raises(rs.ViewerUnreachable) as err:
        rs.make_rerun_sink(connect=str(port))
    msg = str(err.value)
    assert "\n" not in msg and f"127.0.0.1:{port}/relay" in msg and "--rrd" in msg
    with pytest.raises(rs.RerunSinkError, match="expected a port or"):
        rs.make_rerun_sink(connect="http://example")


def test_spawn_without_a_display_is_a_one_line_error(monkeypatch):
    """The real viewer binary on a machine without a display exits at start; --spawn says so in one line."""
    import sys

    if not sys.platform.startswith("linux") or rs.find_rerun_binary() is None:
        pytest.skip("needs Linux and the rerun binary")
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(rs.RerunSinkError) as err:
        rs.make_rerun_sink(spawn=True, spawn_port=_free_port())
    msg = str(err.value)
    assert "\n" not in msg and "did not start" in msg and "--rrd" in msg


def test_rrd_together_with_connect(replay, tmp_path):
    """--rrd and --connect at once: the file and the server both get the whole episode."""
    exe = rs.find_rerun_binary()
    if exe is None:
        pytest.skip("no rerun binary")
    trace = replay[0][0]
    port, saved, rrd = _free_port(), tmp_path / "received.rrd", tmp_path / "file.rrd"
    server = subprocess.Popen(
        [exe, "--serve-relay", "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 30
        _wait_for_port(port, server, deadline)
        sink, close = rs.make_rerun_sink(rrd=str(rrd), connect=str(port))
        sink(trace)
        close()
        assert sorted(read_rrd(rrd)[rs.recording_id(trace)][P.ALLIES].steps) == list(range(trace.n_steps + 1))
        assert _wait_for_episode(saved, trace, deadline) == list(range(trace.n_steps + 1))
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()


def test_replay_cli_takes_rrd_connect_and_spawn_together():
    from mcrr_core.cli import build_parser

    args = build_parser().parse_args(
        ["replay", "ck", "--task", "2s3z", "--rrd", "x.rrd", "--connect", "9876", "--spawn"]
    )
    assert (args.rrd, args.connect, args.spawn) == ("x.rrd", "9876", True)
