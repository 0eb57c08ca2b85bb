"""Role profiles, names and matching: planted behaviour gives the hand-computed numbers and the
planted names; a planted permutation of labels is recovered; the clustered space is recorded
and shown; a real replay of an untrained checkpoint gives shares that sum to 1."""

import json
import math

import numpy as np
import pytest

from mcrr_core.env.layout import UNIT_TYPES
from mcrr_core.replay.trace import TRACE_FORMAT, TRACE_VERSION, Trace, load_trace, save_trace
from mcrr_core.roles import (
    ACTION_KINDS,
    match_recordings,
    profile_recording,
    profile_windows,
    role_table_markdown,
    sliding_profiles,
    sliding_windows,
    window_bounds,
)

# ----------------------------------------------------------------------------- a planted battle
# 7 agents vs 2 enemies, static positions (x right, y up), T steps, labels fixed:
#   cluster 0 = agents 0, 1, 2 (marines, front, x = 15): attack enemy 0 (unit 7); agent 2 attacks
#               enemy 1 (unit 8, a marauder) on even steps instead
#   cluster 1 = agents 3, 4 (marines, x = 5): always move west, away from the enemies (x = 20)
#   cluster 2 = agents 5, 6 (medivacs, x = 4): always heal ally 0
ALLY_TYPES = ("marine",) * 5 + ("medivac",) * 2
ENEMY_TYPES = ("marine", "marauder")
ALLY_POS = [(15, 10), (15, 12), (15, 11), (5, 10), (5, 12), (4, 10), (4, 12)]
ENEMY_POS = [(20, 10), (20, 12)]
PLANTED = np.array([0, 0, 0, 1, 1, 2, 2])
HP_MAX = {"marine": 45.0, "marauder": 125.0, "medivac": 150.0}
HP_NOW = {0: 30.0, 1: 30.0, 2: 30.0, 3: 45.0, 4: 45.0, 5: 75.0, 6: 75.0}


def planted_trace(
    T: int = 10, labels=None, checkpoint="planted", seed=0, dead_from: dict | None = None, task="planted-map"
) -> Trace:
    """Agents behave as PLANTED says; `labels` [N] names their clusters (default PLANTED); the role
    vectors z (and e) sit around one point per planted behaviour."""
    labels = PLANTED if labels is None else np.asarray(labels)
    N, M = len(ALLY_TYPES), len(ENEMY_TYPES)
    U, E, X, S = N + M, N - 1 + M, 1 + N + M, max(N, M)
    A = 6 + S
    names = list(ALLY_TYPES) + list(ENEMY_TYPES)
    rng = np.random.default_rng(seed)
    pos = np.broadcast_to(np.array(ALLY_POS + ENEMY_POS, np.float32), (T + 1, U, 2)).copy()
    hp_max = np.array([HP_MAX[n] for n in names], np.float32)
    hp = np.broadcast_to(np.array([HP_NOW.get(u, hp_max[u]) for u in range(U)], np.float32), (T + 1, U)).copy()
    alive = np.ones((T + 1, U), np.uint8)
    for i, t0 in (dead_from or {}).items():
        alive[t0:, i] = 0
        hp[t0:, i] = 0
    action = np.zeros((T, N), np.int32)
    target = np.full((T + 1, U), -1, np.int32)
    for t in range(T):
        for i in range(N):
            c = PLANTED[i]
            if c == 0:
                j = 1 if (i == 2 and t % 2 == 0) else 0
                action[t, i], target[t, i] = 6 + j, N + j
            elif c == 1:
                action[t, i] = 5  # move west
            else:
                action[t, i], target[t, i] = 6, 0  # heal ally 0
    living = alive[:T, :N].astype(bool)
    action = np.where(living, action, 0)
    target[:T, :N] = np.where(living, target[:T, :N], -1)
    avail = np.ones((T, N, A), np.uint8)
    avail[:, :, 0] = 0  # no-op is for the dead only
    avail[~living] = 0
    avail[~living, 0] = 1
    q = np.broadcast_to(np.arange(A, dtype=np.float32), (T, N, A)).copy()
    q = np.where(avail > 0, q, np.nan).astype(np.float32)
    q_chosen = np.take_along_axis(np.nan_to_num(q), action[..., None].astype(np.int64), -1)[..., 0]
    centres = np.eye(3, 8, dtype=np.float32) * 10
    role = (centres[PLANTED][None] + 0.01 * rng.standard_normal((T, N, 8))).astype(np.float32)
    cluster = np.where(living, labels[None, :], -1).astype(np.int32)
    unit_names = [f"ally {u} ({n})" if u < N else f"enemy {u - N} ({n})" for u, n in enumerate(names)]
    header = {
        "format": TRACE_FORMAT,
        "version": TRACE_VERSION,
        "status": "complete",
        "checkpoint": checkpoint,
        "checkpoint_path": f"/ckpt/{checkpoint}",
        "variant": "mcrr",
        "series": "test",
        "task": task,
        "task_kind": "source",
        "seed": seed,
        "episode": 0,
        "n_agents": N,
        "n_enemies": M,
        "n_steps": T,
        "unit_names": unit_names,
        "unit_type_names": list(UNIT_TYPES),
        "entity_names": [[unit_names[v] for v in range(U) if v != i] for i in range(N)],
        "mixer_token_names": ["env"] + unit_names,
        "n_clusters": 3,
        "cluster_on": "role",
        "won": True,
        "return": 1.0,
    }
    arrays = {
        "unit_pos": pos,
        "unit_hp": hp,
        "unit_shield": np.zeros((T + 1, U), np.float32),
        "unit_alive": alive,
        "unit_target": target,
        "unit_hp_max": hp_max,
        "unit_shield_max": np.zeros(U, np.float32),
        "unit_type": np.array([UNIT_TYPES.index(n) for n in names], np.int32),
        "unit_team": np.array([0] * N + [1] * M, np.int32),
        "action": action,
        "avail": avail,
        "q": q,
        "q_chosen": q_chosen.astype(np.float32),
        "embedding": role.copy(),
        "role": role,
        "entity_attention": np.full((T, N, 1, E), 1.0 / E, np.float32),
        "mixer_attention": np.full((T, N, X), 1.0 / X, np.float32),
        "reward": np.zeros(T, np.float32),
        "q_tot": np.zeros(T, np.float32),
        "cluster_step": cluster,
        "cluster_episode": cluster.copy(),
        "cluster_quality": np.zeros(T, np.float32),
    }
    return Trace(header=header, arrays=arrays)


def test_planted_profiles_are_the_hand_computed_numbers():
    T = 10
    rr = profile_recording(planted_trace(T))
    c0, c1, c2 = rr.clusters
    assert [c0.name, c1.name, c2.name] == ["front-line focus fire", "back-line retreating", "back-line healer"]
    assert [c0.share, c1.share, c2.share] == pytest.approx([3 / 7, 2 / 7, 2 / 7])
    assert c0.unit_types == {"marine": 1.0} and c2.unit_types == {"medivac": 1.0}
    assert c0.actions["attack"] == 1.0 and c1.actions["move_west"] == 1.0 and c2.actions["heal"] == 1.0
    for p in rr.clusters:
        assert set(p.actions) == set(ACTION_KINDS) and sum(p.actions.values()) == pytest.approx(1.0)
    # team's most-attacked target each step is enemy 0 (2 or 3 attackers); agent 2 hits enemy 1 on
    # the 5 even steps of 10: 25 of 30 attack steps on the focus target
    assert c0.focus_fire == pytest.approx(25 / 30)
    assert c0.targets == pytest.approx({"marine": 25 / 30, "marauder": 5 / 30})
    assert math.isnan(c1.focus_fire) and c1.targets == {}
    assert c2.heal_targets == {"marine": 1.0} and c2.targets == {}
    assert [c0.hp, c1.hp, c2.hp] == pytest.approx([30 / 45, 1.0, 0.5])
    # nearest enemy: (15,10)->5, (15,12)->5, (15,11)->sqrt(26); 15; 16
    assert [c0.dist_enemy, c1.dist_enemy, c2.dist_enemy] == pytest.approx([(10 + math.sqrt(26)) / 3, 15, 16])
    # team centroid (9, 11)
    assert [c0.dist_centroid, c1.dist_centroid, c2.dist_centroid] == pytest.approx(
        [(2 * math.sqrt(37) + 6) / 3, math.sqrt(17), math.sqrt(26)]
    )
    # distances to the enemy centroid (20, 11): median sqrt(226) (agents 3, 4): strictly closer = front
    assert [c0.front_share, c1.front_share, c2.front_share] == [1.0, 0.0, 0.0]
    assert c1.retreat == 1.0 and math.isnan(c0.retreat)
    # Q = action index; legal actions 1..12, mean 6.5; agent 2 picks action 7 on even steps
    assert c0.q_chosen == pytest.approx((6 * 25 + 7 * 5) / 30)
    assert c0.q_margin == pytest.approx((6 * 25 + 7 * 5) / 30 - 6.5)
    assert [c1.q_chosen, c1.q_margin, c2.q_chosen, c2.q_margin] == pytest.approx([5, -1.5, 6, -0.5])
    assert [c0.dwell_steps, c1.dwell_steps, c2.dwell_steps] == [T, T, T]
    np.testing.assert_array_equal(rr.transitions, np.eye(3))
    np.testing.assert_array_equal(rr.transition_counts, np.diag([3 * (T - 1), 2 * (T - 1), 2 * (T - 1)]))


def test_deaths_dwell_transitions_and_windows():
    """Agent 1 dies at step 5 of 10; agent 3 joins cluster 0 from step 6 (given labels)."""
    T = 10
    tr = planted_trace(T, dead_from={1: 5})
    labels = np.broadcast_to(PLANTED, (T, 7)).copy()
    labels[6:, 3] = 0
    rr = profile_recording(tr, labels=labels)
    living = 7 * T - 5
    c0, c1 = rr.clusters[0], rr.clusters[1]
    assert c0.n_agent_steps == 10 + 5 + 10 + 4 and c0.share == pytest.approx(29 / living)
    assert sum(p.share for p in rr.clusters) == pytest.approx(1.0)
    assert c0.dwell_steps == pytest.approx((10 + 5 + 10 + 4) / 4)  # runs: 10, 5, 10, 4
    assert c1.dwell_steps == pytest.approx((6 + 10) / 2)  # runs: 6 (agent 3), 10 (agent 4)
    assert rr.transition_counts[1, 0] == 1 and rr.transitions[1].sum() == pytest.approx(1.0)
    assert rr.transitions[1, 0] == pytest.approx(1 / 15)  # agent 3: 5 stays + 1 leave; agent 4: 9 stays
    # windows: thirds follow Figure 3's stages; a window is clipped to the episode
    assert window_bounds(T, "early")[0] == (0, 3) and window_bounds(T, "late")[0] == (6, 10)
    late = profile_recording(tr, "late", labels=labels)
    assert late.clusters[0].n_agent_steps == 4 + 4 + 4 and late.window == (6, 10)
    assert profile_recording(tr, (8, 99), labels=labels).window == (8, 10)
    assert sliding_windows(10, 4) == [(0, 4), (4, 8), (6, 10)]
    slides = sliding_profiles(tr, 4, labels=labels)
    assert [s.window for s in slides] == [(0, 4), (4, 8), (6, 10)]
    assert all(sum(p.share for p in s.clusters) == pytest.approx(1.0) for s in slides)


@pytest.mark.parametrize("T", [1, 2])
def test_tiny_recordings_dead_agents_and_any_k(T):
    tr = planted_trace(T)
    for rr in profile_windows(tr):
        used = [p for p in rr.clusters if p.share > 0]
        if rr.window[1] > rr.window[0]:
            assert sum(p.share for p in used) == pytest.approx(1.0)
        else:
            assert not used and all(p.name == "unused" for p in rr.clusters)
        assert "| role |" in role_table_markdown(rr)
    dead = planted_trace(T, dead_from={i: 0 for i in range(7)})
    rr = profile_recording(dead)
    assert all(p.share == 0 and p.name == "unused" and math.isnan(p.hp) for p in rr.clusters)
    json.dumps(rr.as_dicts())  # NaN -> null: valid JSON
    for k in (1, 5):
        lab = np.arange(7)[None, :].repeat(T, 0) % k
        rr = profile_recording(tr, labels=lab, k=k)
        assert rr.k == k and rr.transitions.shape == (k, k)
        assert sum(p.share for p in rr.clusters) == pytest.approx(1.0)


@pytest.mark.parametrize("across_checkpoints", [False, True])
def test_matching_recovers_a_planted_permutation(across_checkpoints):
    perm = np.array([2, 0, 1])  # cluster c of A is cluster perm[c] of B
    a = planted_trace(12, seed=0)
    b = planted_trace(12, labels=perm[PLANTED], seed=1, checkpoint="other" if across_checkpoints else "planted")
    m = match_recordings([a, b])
    assert m.method == ("profile" if across_checkpoints else "centroid")
    assert m.maps[1] == {int(perm[c]): c for c in range(3)}
    assert sorted(p.clusters for p in m.pairs) == sorted((c, int(perm[c])) for c in range(3))
    assert all(p.distance < 0.1 for p in m.pairs)  # planted behaviour and centroids are identical
    np.testing.assert_array_equal(m.relabel(1, b.cluster_step), a.cluster_step)


def test_roles_command_json_keys_and_match(tmp_path, capsys):
    from mcrr_core.cli import main

    pa = save_trace(planted_trace(8), tmp_path / "a" / "episode_000.trace.safetensors")
    save_trace(
        planted_trace(8, labels=np.array([1, 1, 1, 2, 2, 0, 0]), seed=1),
        tmp_path / "b" / "episode_000.trace.safetensors",
    )
    assert main(["roles", str(tmp_path), "--json", "--match", "--csv", str(tmp_path / "roles.csv")]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    rows = [x for x in lines if "cluster" in x]
    matches = [x for x in lines if "match" in x]
    required = {
        "recording",
        "cluster",
        "name",
        "share",
        "unit_types",
        "actions",
        "focus_fire",
        "hp",
        "dist_enemy",
        "front_share",
        "q_chosen",
        "dwell_steps",
    }
    assert len(rows) == 6 and all(required <= set(r) for r in rows)
    assert all(sum(r["actions"].values()) == pytest.approx(1.0) for r in rows)
    assert {r["name"] for r in rows} == {"front-line focus fire", "back-line retreating", "back-line healer"}
    assert len(matches) == 3 and all({"match", "recordings", "clusters", "distance"} <= set(x) for x in matches)
    assert {tuple(x["clusters"]) for x in matches} == {(0, 1), (1, 2), (2, 0)}
    assert (tmp_path / "roles.csv").read_text().count("\n") == 7
    assert main(["roles", str(pa), "--window", "late"]) == 0
    out = capsys.readouterr().out
    assert "window late" in out and "front-line focus fire" in out
    assert main(["roles", str(tmp_path / "missing")]) == 2
    assert "no such trace file or folder" in capsys.readouterr().err


# ----------------------------------------------------------------------------- a real replay
@pytest.fixture(scope="module")
def replays(tmp_path_factory):
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.replay.runner import replay_checkpoint

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("roles")
    ckpt = save_untrained_checkpoint(root / "fresh", source_tasks=("MMM",), hidden=32, heads=2, mixer_embed=16)
    out = {}
    for on in (None, "embedding"):
        out[on or "default"] = replay_checkpoint(
            ckpt, "MMM", episodes=1, seed=0, out_dir=root / f"rec-{on}", cluster_on=on, log=lambda *_: None
        )[0]
    return out


def test_replay_clusters_z_by_default_and_e_when_asked(replays):
    from mcrr_core.roles.space import step_silhouettes

    z, e = replays["default"], replays["embedding"]
    assert z.header["cluster_on"] == "role" and e.header["cluster_on"] == "embedding"
    assert load_trace(z.path).header["cluster_on"] == "role"
    # cluster_quality is the silhouette in the clustered space
    np.testing.assert_allclose(z.cluster_quality, step_silhouettes(z.role, z.cluster_step), atol=1e-5, equal_nan=True)
    np.testing.assert_allclose(
        e.cluster_quality, step_silhouettes(e.embedding, e.cluster_step), atol=1e-5, equal_nan=True
    )


def test_replay_command_takes_cluster_on():
    from mcrr_core.cli import build_parser

    args = build_parser().parse_args(["replay", "CKPT", "--task", "MMM", "--cluster-on", "embedding"])
    assert args.cluster_on == "embedding"
    assert build_parser().parse_args(["replay", "CKPT", "--task", "MMM"]).cluster_on is None  # z, or e without roles


def test_cluster_on_changes_the_captions(replays):
    from viz_app.dashboard.roles_tab import cluster_caption

    z, e = replays["default"], replays["embedding"]
    assert cluster_caption(z.header, "t-SNE", "role") == "colour: k-means k=3 on z, per step; position: t-SNE of z"
    assert cluster_caption(e.header, "PCA", "role") == "colour: k-means k=3 on e, per step; position: PCA of z"


def test_real_replay_profiles_sum_to_one(replays):
    tr = replays["default"]
    for rr in profile_windows(tr):
        used = [p for p in rr.clusters if p.n_agent_steps]
        if not used:
            continue
        assert sum(p.share for p in rr.clusters) == pytest.approx(1.0)
        for p in used:
            assert sum(p.actions.values()) == pytest.approx(1.0)
            assert 0 <= p.hp <= 1 and p.dwell_steps >= 1
            assert p.name != "unused"
    # MMM has medivacs: their targeted actions are heals, of allies
    rr = profile_recording(tr)
    heals = sum(p.actions["heal"] * p.n_agent_steps for p in rr.clusters)
    medivac_steps = sum(p.unit_types.get("medivac", 0) * p.n_agent_steps for p in rr.clusters)
    assert heals <= medivac_steps + 1e-9


def test_recluster_without_a_new_replay(replays):
    from mcrr_core.replay.role_clusters import cluster_trace

    tr = replays["default"]
    labels, quality = cluster_trace(tr.arrays, "embedding", 3)
    T, N = tr.action.shape
    alive = tr.unit_alive[:T, :N].astype(bool)
    assert labels.shape == (T, N) and np.all((labels >= 0) == alive) and labels.max() < 3
    rr = profile_recording(tr, labels=labels)
    assert sum(p.share for p in rr.clusters) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="cluster_on 'x'"):
        cluster_trace(tr.arrays, "x", 3)


# ----------------------------------------------------------------------------- the dashboard's Roles tab
@pytest.fixture
def planted_root(tmp_path):
    a = planted_trace(12)
    a.header.update(task="unseen-map", task_kind="unseen", task_weights={"src-a": 0.7, "src-b": 0.3})
    save_trace(a, tmp_path / "a" / "episode_000.trace.safetensors")
    b = planted_trace(12, labels=np.array([2, 2, 2, 0, 0, 1, 1]), seed=1)
    save_trace(b, tmp_path / "b" / "episode_000.trace.safetensors")
    return tmp_path


def _text(component) -> str:
    """All strings inside a Dash component tree."""
    if isinstance(component, str):
        return component
    if isinstance(component, (list, tuple)):
        return " ".join(_text(c) for c in component)
    children = getattr(component, "children", None)
    return _text(children) if children is not None else ""


def test_roles_tab_cards_caption_and_transfer_weights(planted_root):
    from viz_app.dashboard.roles_tab import roles_view, step_window

    cap, cards, trans, transfer = roles_view(planted_root, "a/episode_000.trace.safetensors", "all", 20, 0, "recorded")
    assert len(cards) == 3
    text = _text(cards)
    for name in ("front-line focus fire", "back-line retreating", "back-line healer"):
        assert name in text
    assert "colour: k-means k=3 on z, per step; position: PCA of z" in _text(cap)
    np.testing.assert_array_equal(trans["data"][0]["z"], np.eye(3))
    assert "src-a" in _text(transfer) and "0.70" in _text(transfer)
    # the window "around the step": W steps centred on it, inside the episode
    assert step_window(12, 0, 4) == (0, 4) and step_window(12, 6, 4) == (4, 8) and step_window(12, 11, 4) == (8, 12)
    cap, cards, _, _ = roles_view(planted_root, "a/episode_000.trace.safetensors", "step", 4, 11, "recorded")
    assert "steps 8–11" in _text(cap)
    # re-cluster on e without a new replay: the caption says so, the planted roles are found again
    cap, cards, _, _ = roles_view(planted_root, "a/episode_000.trace.safetensors", "all", 20, 0, "embedding")
    assert "on e, per step" in _text(cap)
    for name in ("front-line focus fire", "back-line retreating", "back-line healer"):
        assert name in _text(cards)
    # a path outside the root is refused with a message, no cards
    cap, cards, _, _ = roles_view(planted_root, "../x.trace.safetensors", "all", 20, 0, "recorded")
    assert cards == [] and "refused" in _text(cap)


def test_matched_roles_and_hovers_in_the_views(planted_root):
    from viz_app.dashboard.data import load_view
    from viz_app.dashboard.roles_tab import with_matched_roles

    va = load_view(planted_root / "a" / "episode_000.trace.safetensors")
    vb = load_view(planted_root / "b" / "episode_000.trace.safetensors")
    (ma, mb), note = with_matched_roles([va, vb])
    np.testing.assert_array_equal(mb.cluster, ma.cluster)  # b's permuted labels renumbered to a's roles
    # b's hovers name the matched role, not b's own cluster number
    from viz_app.dashboard.role_labels import role_text

    assert (vb.cluster != mb.cluster).any()
    for t, i in [(0, 0), (1, 3), (2, 5)]:
        assert mb.hover[t, i].split("<br>")[2] == role_text(mb.role_names, int(mb.cluster[t, i]))
        assert mb.hover[t, i].split("<br>")[3] == vb.hover[t, i].split("<br>")[3]  # the action line kept
    assert "centroid distance in z" in note and note.endswith("position: PCA of z")
    # every point's hover says the action taken, its target and its Q
    assert "attack → enemy 0 (marine) · Q 6.00" in va.hover[1, 0]
    assert "heal → ally 0 (marine) · Q 6.00" in va.hover[0, 5]
    assert "move west · Q 5.00" in va.hover[0, 3]
    from viz_app.dashboard import figures as fg

    agents = next(d for d in fg.map_figure(va, 1)["data"] if d.get("name") == "agents")
    assert "attack → enemy 0 (marine) · Q 6.00" in agents["hovertext"][0]
    assert va.cluster_caption("t-SNE") == "colour: k-means k=3 on z, per step; position: t-SNE of z"


def test_every_map_of_the_simulator_profiles(tmp_path):
    """Every team of every series (3m to MMM6, medivacs included), K = 3 and K = 5, with deaths:
    shares over clusters and action shares sum to 1, heals come only from clusters with medivacs."""
    from mcrr_core.env.maps import get_map, maps_of_series
    from viz_app.synthetic_traces import make_trace

    names = [m.name for s in ("SZ", "M", "MMM") for m in maps_of_series(s)]
    assert "3m" in names and "MMM6" in names
    for name in names:
        m = get_map(name)
        for k in (3, 5):
            tr = make_trace(
                n_steps=30,
                seed=len(name),
                allies=tuple(m.ally_units),
                enemies=tuple(m.enemy_units),
                n_clusters=k,
                task=name,
                role_dim=8,
                embed_dim=8,
                n_heads=1,
            )
            rr = profile_recording(tr)
            assert rr.k >= k and sum(p.share for p in rr.clusters) == pytest.approx(1.0), name
            for p in rr.clusters:
                if p.n_agent_steps:
                    assert sum(p.actions.values()) == pytest.approx(1.0), name
                if p.actions["heal"] > 0:
                    assert "medivac" in p.unit_types, name


def test_matching_chooses_the_distance_per_recording():
    """Against the first recording: centroids for one of its checkpoint, profiles for another's."""
    a = planted_trace(12, seed=0)
    b = planted_trace(12, labels=np.array([1, 1, 1, 2, 2, 0, 0]), seed=1)
    c = planted_trace(12, labels=np.array([2, 2, 2, 0, 0, 1, 1]), seed=2, checkpoint="other")
    m = match_recordings([a, b, c])
    assert m.methods == ["centroid", "profile"] and m.method == "mixed"
    assert m.maps[1] == {1: 0, 2: 1, 0: 2} and m.maps[2] == {2: 0, 0: 1, 1: 2}
    assert {p.method for p in m.pairs if p.recordings[1] == m.recordings[2]} == {"profile"}
    with pytest.raises(ValueError, match="centroid matching needs one checkpoint"):
        match_recordings([a, c], method="centroid")


def test_cluster_on_role_without_a_role_encoder_is_a_clear_error(tmp_path):
    from mcrr_core.learn.fresh import save_untrained_checkpoint
    from mcrr_core.replay.runner import replay_checkpoint

    ck = save_untrained_checkpoint(
        tmp_path / "q", variant="qmix", source_tasks=("3m",), hidden=16, heads=2, mixer_embed=8
    )
    with pytest.raises(ValueError, match=r"cannot cluster on role \(z\): the checkpoint has no role encoder"):
        replay_checkpoint(ck, "3m", out_dir=tmp_path / "rec", cluster_on="role", log=lambda *_: None)
    tr = replay_checkpoint(ck, "3m", out_dir=tmp_path / "rec", log=lambda *_: None)[0]
    assert tr.header["cluster_on"] == "embedding" and tr.role.shape[-1] == 0
    rr = profile_recording(tr)
    assert rr.cluster_on == "embedding" and sum(p.share for p in rr.clusters) == pytest.approx(1.0)


def test_names_within_a_recording_are_distinct_by_what_differs():
    from mcrr_core.roles.naming import distinct_names, name_quantities

    def q(attack, move, front):
        moves = {"move_north": move / 2, "move_east": move / 2}
        return name_quantities({"attack": attack, **moves, "stop": 1 - attack - move}, 0.5, 0.5, front)

    names = ["back-line mixed move/attack", "back-line mixed attack/move", "front-line focus fire"]
    # the two back-line clusters differ most in their attack share (0.45 vs 0.20; move 0.40 vs 0.35)
    quantities = [q(0.20, 0.40, 0.3), q(0.45, 0.35, 0.3), q(0.8, 0.1, 0.9)]
    assert distinct_names(names, quantities) == [
        "back-line mixed move/attack · attack 20%",
        "back-line mixed attack/move · attack 45%",
        "front-line focus fire",
    ]
    # equal names with equal numbers: the cluster id tells them apart; "unused" stays as it is
    same = [q(0.8, 0.1, 0.9)] * 2 + [q(0, 0, 0)]
    assert distinct_names(["front-line focus fire"] * 2 + ["unused"], same) == [
        "front-line focus fire · #0",
        "front-line focus fire · #1",
        "unused",
    ]
    # names that already differ are kept
    assert distinct_names(["a b", "c d"], quantities[:2]) == ["a b", "c d"]
