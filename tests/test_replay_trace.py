"""Replay traces: exact round trip, schema checks, attention normalisation, stable role colours,
determinism under a seed."""

import json

import numpy as np
import pytest

from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.replay.role_clusters import raw_step_labels, step_clusters
from mcrr_core.replay.runner import replay_checkpoint
from mcrr_core.replay.trace import HEADER_KEY, TraceError, list_traces, load_trace, read_header, save_trace


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    torch.set_num_threads(1)
    return save_untrained_checkpoint(tmp_path_factory.mktemp("ckpt") / "fresh", source_tasks=("2s3z", "3s5z"))


@pytest.fixture(scope="module")
def replay(checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "fresh-2s3z-s0"
    traces = replay_checkpoint(checkpoint, "2s3z", episodes=1, seed=0, out_dir=out, log=lambda *_: None)
    return traces[0], out


def test_round_trip_is_exact(replay, tmp_path):
    trace, out = replay
    loaded = load_trace(out / "episode_000.trace.safetensors")
    assert loaded.header == trace.header
    for k, v in trace.arrays.items():
        np.testing.assert_array_equal(loaded.arrays[k], v, err_msg=k)
    assert loaded.header["status"] == "complete" and loaded.n_steps == len(loaded.reward)


def test_loader_rejects_truncated_and_other_versions(replay, tmp_path):
    _, out = replay
    data = (out / "episode_000.trace.safetensors").read_bytes()
    cut = tmp_path / "cut.trace.safetensors"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TraceError, match="cut.trace.safetensors: (damaged|truncated)"):
        load_trace(cut)
    trace = load_trace(out / "episode_000.trace.safetensors")
    trace.header["version"] = 99
    from safetensors.numpy import save

    other = tmp_path / "v99.trace.safetensors"
    other.write_bytes(save(trace.arrays, metadata={HEADER_KEY: json.dumps(trace.header)}))
    with pytest.raises(TraceError, match="version 99 is not supported"):
        load_trace(other)
    foreign = tmp_path / "foreign.trace.safetensors"
    foreign.write_bytes(save({"x": np.zeros(3, np.float32)}))
    with pytest.raises(TraceError, match="not an mcrr trace"):
        read_header(foreign)
    listed = {i.path.name: i for i in list_traces(tmp_path)}
    assert listed["cut.trace.safetensors"].error and listed["foreign.trace.safetensors"].error


def test_save_refuses_inconsistent_arrays(replay, tmp_path):
    trace, _ = replay
    bad = load_trace(trace.path)
    bad.arrays["q_tot"] = bad.arrays["q_tot"][:-1]
    with pytest.raises(TraceError, match="q_tot"):
        save_trace(bad, tmp_path / "bad.trace.safetensors")


def test_attention_sums_to_one_over_visible_and_zero_on_masked(checkpoint, tmp_path):
    # rerun the steps to get the masks: the trace's attention rows vs the visibility the agent had
    from mcrr_core.env.combat_env import CombatEnv

    trace = replay_checkpoint(checkpoint, "2s3z", episodes=1, seed=0, out_dir=tmp_path, log=lambda *_: None)[0]
    env = CombatEnv("2s3z", batch_size=1, seed=0, auto_reset=False)
    obs = env.reset()
    for t in range(trace.n_steps):
        mask = obs.obs_entity_mask[0]  # [N, E]
        att = trace.entity_attention[t]  # [N, heads, E]
        visible_rows = mask.any(-1)
        np.testing.assert_allclose(att.sum(-1)[visible_rows], 1.0, atol=1e-5)
        assert np.all(att.transpose(1, 0, 2)[:, ~mask] == 0)
        mix = trace.mixer_attention[t]
        np.testing.assert_allclose(mix.sum(-1), 1.0, atol=1e-5)
        dead_tokens = np.concatenate([[False], ~trace.unit_alive[t].astype(bool)])
        assert np.all(mix[:, dead_tokens] == 0)
        obs = env.step(trace.action[t][None]).obs


def test_cluster_colours_survive_a_relabelled_kmeans_output(replay):
    trace, _ = replay
    emb = trace.embedding
    alive = trace.unit_alive[:-1, : trace.n_agents].astype(bool)
    raw = raw_step_labels(emb, alive, 3, seed=0)
    labels, _ = step_clusters(emb, alive, 3, raw=raw)
    rng = np.random.default_rng(0)
    permuted = raw.copy()
    for t in range(len(raw)):  # a different relabelling at every step
        perm = rng.permutation(3)
        permuted[t][raw[t] >= 0] = perm[raw[t][raw[t] >= 0]]
    labels_perm, _ = step_clusters(emb, alive, 3, raw=permuted)
    np.testing.assert_array_equal(labels, labels_perm)


def test_matching_follows_a_cluster_that_moves():
    # two clusters swap their raw ids between steps but stay where they are: colours stay
    emb = np.array([[[0.0], [0.1], [5.0]], [[0.05], [0.12], [5.1]]])
    alive = np.ones((2, 3), bool)
    raw = np.array([[0, 0, 1], [1, 1, 0]])
    labels, _ = step_clusters(emb, alive, 2, raw=raw)
    assert labels[0].tolist() == labels[1].tolist() == [0, 0, 1]


def test_same_seed_same_trace(checkpoint, tmp_path):
    a = replay_checkpoint(checkpoint, "3s5z", episodes=1, seed=4, out_dir=tmp_path / "a", log=lambda *_: None)[0]
    b = replay_checkpoint(checkpoint, "3s5z", episodes=1, seed=4, out_dir=tmp_path / "b", log=lambda *_: None)[0]
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)


def test_unseen_task_without_representation_is_fitted_or_refused(checkpoint, tmp_path):
    with pytest.raises(ValueError, match="run `mcrr transfer"):
        replay_checkpoint(checkpoint, "1s8z", out_dir=tmp_path, fit_missing=False, log=lambda *_: None)


@pytest.mark.parametrize("variant", ["refil", "updet"])
def test_baseline_variants_replay_without_roles(variant, tmp_path):
    """The paper's other baselines replay like the rest: no role vectors (clusters come from the
    embeddings), attention zero on entities the agent does not see; updet's entity weights
    leave the rest of the mass on its own and recurrent-state tokens."""
    from mcrr_core.env.combat_env import CombatEnv

    ckpt = save_untrained_checkpoint(
        tmp_path / variant, variant=variant, source_tasks=("2s3z",), hidden=16, heads=2, mixer_embed=8
    )
    trace = replay_checkpoint(ckpt, "3s5z", episodes=1, seed=0, out_dir=tmp_path / "rec", log=lambda *_: None)[0]
    assert trace.header["variant"] == variant and trace.role.shape[-1] == 0
    assert trace.header["cluster_on"] == "embedding"
    env = CombatEnv("3s5z", batch_size=1, seed=0, auto_reset=False)
    obs = env.reset()
    for t in range(trace.n_steps):
        mask, att = obs.obs_entity_mask[0], trace.entity_attention[t]  # [N, E], [N, heads, E]
        assert np.all(att.transpose(1, 0, 2)[:, ~mask] == 0)
        assert np.all(att.sum(-1) <= 1 + 1e-5)
        obs = env.step(trace.action[t][None]).obs


def test_return_to_go_discounts_the_rewards_that_follow(replay):
    """G_t = r_t + gamma G_(t+1): rewards [1, 0, 2] at gamma 0.5 give [1.5, 1, 2]; a replay
    carries its checkpoint's gamma, a trace without one has no return to go."""
    from mcrr_core.replay.trace import Trace, discounted_return_to_go

    assert np.allclose(discounted_return_to_go(np.array([1.0, 0.0, 2.0]), 0.5), [1.5, 1.0, 2.0])
    trace = replay[0]
    g = trace.return_to_go()
    assert trace.header["gamma"] == 0.99 and g.shape == (trace.n_steps,)
    assert g[0] == pytest.approx(sum(0.99**t * r for t, r in enumerate(trace.reward.astype(np.float64))), rel=1e-5)
    header = {k: v for k, v in trace.header.items() if k != "gamma"}
    assert Trace(header=header, arrays=trace.arrays).return_to_go() is None


# ------------------------------------------------------------------ the header validator
def _crafted(trace, path, extra: bytes = b""):
    """Write a trace without validation, as a careless or hostile tool would (+ trailing bytes)."""
    from safetensors.numpy import save

    path.write_bytes(
        save(
            {k: np.ascontiguousarray(v) for k, v in trace.arrays.items()},
            metadata={HEADER_KEY: json.dumps(trace.header)},
        )
        + extra
    )
    return path


@pytest.mark.parametrize(
    "field,value,expected",
    [
        ("n_clusters", 1_000_000_000, "n_clusters"),
        ("n_clusters", 11, "from 1 to 10"),
        ("n_clusters", 0, "n_clusters"),
        ("n_clusters", "3", "n_clusters"),
        ("n_agents", True, "n_agents"),
        ("n_agents", 10**9, "n_agents"),
        ("n_steps", -1, "n_steps"),
        ("n_steps", 10**9, "n_steps"),
        ("return", float("nan"), "finite"),
        ("return", "1.0", "return"),
        ("gamma", 2.0, "gamma"),
        ("won", "yes", "won"),
        ("status", "done", "status"),
        ("checkpoint", "x" * 10_000, "checkpoint"),
        ("cluster_on", "colour", "cluster_on"),
        ("seed", 1.5, "seed"),
        ("unit_names", ["a"] * 3, "unit_names"),
        ("mixer_token_names", None, "mixer_token_names"),
        ("entity_names", [["a"]] * 10, "entity_names"),
        ("map", {"rules": 7}, "map"),
    ],
)
def test_every_header_field_a_view_uses_is_type_and_range_checked(tmp_path, field, value, expected):
    """A 10-agent trace: n_clusters must lie in 1..10, counts within LIMITS, numbers finite,
    name lists as long as the units; the listing refuses a bad one from its header alone."""
    from viz_app.synthetic_traces import make_trace

    trace = make_trace(n_steps=12)
    trace.header[field] = value
    path = _crafted(trace, tmp_path / "bad.trace.safetensors")
    with pytest.raises(TraceError, match=expected) as e:
        read_header(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value) and len(str(e.value)) < 300
    with pytest.raises(TraceError, match=expected):
        load_trace(path)


@pytest.mark.parametrize("cluster_on", ["embedding", "role", None])
def test_the_bounds_themselves_are_accepted(tmp_path, cluster_on):
    from viz_app.synthetic_traces import make_trace

    trace = make_trace(n_steps=12)
    trace.header.update(n_clusters=10, gamma=1.0, cluster_on=cluster_on)
    path = save_trace(trace, tmp_path / "ok.trace.safetensors")
    assert read_header(path)["n_clusters"] == 10 and load_trace(path).n_steps == 12


def test_a_file_larger_than_its_header_is_refused_before_it_is_read(tmp_path):
    """50 MB of trailing bytes behind a 12-step trace: refused from the first bytes, without
    the file being loaded (peak Python allocation far below its size)."""
    import tracemalloc

    from viz_app.synthetic_traces import make_trace

    path = _crafted(make_trace(n_steps=12), tmp_path / "big.trace.safetensors", extra=b"\0" * (50 << 20))
    tracemalloc.start()
    try:
        with pytest.raises(TraceError, match="larger than its header describes"):
            load_trace(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 5 << 20
    with pytest.raises(TraceError, match="larger than its header describes"):
        read_header(path)


def test_array_sizes_disagreeing_with_the_header_are_refused_from_the_header(tmp_path):
    """The listing reads headers only: a header saying 12 steps over 40-step arrays is refused there."""
    from viz_app.synthetic_traces import make_trace

    trace = make_trace(n_steps=40)
    trace.header["n_steps"] = 12
    with pytest.raises(TraceError, match="array 'unit_pos' is float32\\[41, 20, 2\\], expected float32\\[13, 20, 2\\]"):
        read_header(_crafted(trace, tmp_path / "lie.trace.safetensors"))
    listed = list_traces(tmp_path)
    assert listed[0].error and "unit_pos" in listed[0].error


@pytest.mark.parametrize(
    "name,value,expected",
    [
        ("unit_pos", np.inf, "'unit_pos' holds NaN or infinite"),
        ("reward", np.nan, "'reward' holds NaN"),
        ("entity_attention", np.nan, "'entity_attention' holds NaN"),
        ("cluster_step", 7, "'cluster_step' holds values outside -1..2"),
        ("unit_target", 99, "'unit_target' holds values outside -1..19"),
        ("action", -3, "'action' holds values outside"),
    ],
)
def test_array_values_a_view_draws_are_checked(tmp_path, name, value, expected):
    from viz_app.synthetic_traces import make_trace

    trace = make_trace(n_steps=12)
    trace.arrays[name] = trace.arrays[name].copy()
    trace.arrays[name].flat[5] = value
    with pytest.raises(TraceError, match=expected):
        load_trace(_crafted(trace, tmp_path / "v.trace.safetensors"))
    with pytest.raises(TraceError, match=expected):
        save_trace(trace, tmp_path / "w.trace.safetensors")


def test_a_real_replay_passes_every_check(replay):
    trace, out = replay
    header = read_header(out / "episode_000.trace.safetensors")
    assert 1 <= header["n_clusters"] <= header["n_agents"]
    # replays cluster the vector the views plot: z with a role encoder, else e
    assert header["cluster_on"] == ("role" if trace.role.shape[-1] > 0 else "embedding")
    assert np.isnan(load_trace(out / "episode_000.trace.safetensors").q).any()  # NaN where unavailable, allowed
