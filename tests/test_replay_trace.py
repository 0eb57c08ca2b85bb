"""Replay traces: exact round trip, schema checks, attention normalisation, stable role colours,
determinism under a seed."""
import json

import numpy as np
import pytest

from mcrr_core.learn.fresh import save_untrained_checkpoint
from mcrr_core.replay.role_clusters import raw_step_labels, step_clusters
from mcrr_core.replay.runner import replay_checkpoint
from mcrr_core.replay.trace import (HEADER_KEY, TraceError, list_traces, load_trace, read_header,
                                    save_trace)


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
        mask = obs.obs_entity_mask[0]                        # [N, E]
        att = trace.entity_attention[t]                      # [N, heads, E]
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
    for t in range(len(raw)):                                # a different relabelling at every step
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
    ckpt = save_untrained_checkpoint(tmp_path / variant, variant=variant, source_tasks=("2s3z",),
                                     hidden=16, heads=2, mixer_embed=8)
    trace = replay_checkpoint(ckpt, "3s5z", episodes=1, seed=0, out_dir=tmp_path / "rec", log=lambda *_: None)[0]
    assert trace.header["variant"] == variant and trace.role.shape[-1] == 0
    assert trace.header["cluster_on"] == "embedding"
    env = CombatEnv("3s5z", batch_size=1, seed=0, auto_reset=False)
    obs = env.reset()
    for t in range(trace.n_steps):
        mask, att = obs.obs_entity_mask[0], trace.entity_attention[t]        # [N, E], [N, heads, E]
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
    assert g[0] == pytest.approx(sum(0.99 ** t * r for t, r in enumerate(trace.reward.astype(np.float64))),
                                 rel=1e-5)
    header = {k: v for k, v in trace.header.items() if k != "gamma"}
    assert Trace(header=header, arrays=trace.arrays).return_to_go() is None
