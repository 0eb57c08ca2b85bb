"""SC2's randomness, collisions and heal timing, as the simulator plays them by default, and the
rules a checkpoint keeps: each number here follows from the unit table and the rule it tests."""

import json
from dataclasses import replace

import numpy as np
import pytest

from mcrr_core.env.combat_env import CombatEnv
from mcrr_core.env.layout import N_BASIC_ACTIONS, STOP
from mcrr_core.env.maps import MapSpec, get_map
from mcrr_core.env.scripted import closest, play_scripted, random_legal
from mcrr_core.learn.config import read_checkpoint_config

LOOP = 1 / 22.4
MARINE_COOLDOWN = 0.61


def spec(allies, enemies, opponent="hold_position", **switches):
    return MapSpec(
        name="t", series="t", allies=tuple(allies), enemies=tuple(enemies), limit=100, opponent=opponent, **switches
    )


def placed(map_spec, positions, batch=1, seed=0, **fields):
    env = CombatEnv(map_spec, batch_size=batch, seed=seed, auto_reset=False)
    env.reset()
    env.place(np.broadcast_to(np.array(positions, dtype=float), (batch, len(positions), 2)).copy(), **fields)
    return env


def test_the_maps_play_sc2s_randomness_and_collisions_unless_a_field_turns_them_off():
    m = get_map("3m")
    assert (m.unit_separation, m.cooldown_jitter, m.random_unit_order) == (True, True, True)
    assert m.describe_rules() == "-"
    off = spec(
        [("marine", 1)],
        [("marine", 1)],
        opponent="attack_move",
        unit_separation=False,
        cooldown_jitter=False,
        random_unit_order=False,
    )
    assert off.describe_rules() == "unit separation off, cooldown jitter off, random unit order off"


@pytest.mark.parametrize("jitter", [True, False])
def test_each_cooldown_varies_by_minus_one_to_plus_two_game_loops(jitter):
    # a marine shoots a holding zealot beyond the zealot's reach at loop 0 of the step; its next
    # shot is >= 12.7 loops away, so after the step's 8 loops its cooldown is
    # 0.61 s + j loops - 8 loops, with j drawn from -1, 0, 1, 2 (always 0 without jitter)
    B = 400
    env = placed(
        spec([("marine", 1)], [("zealot", 1)], cooldown_jitter=jitter, random_unit_order=False, unit_separation=False),
        [[10, 16], [15, 16]],
        batch=B,
    )
    env.step(np.full((B, 1), N_BASIC_ACTIONS))
    assert np.all(env.shield[:, 1] == 50 - 6)  # one hit of 6, on the shield
    j = (env.cooldown[:, 0] - MARINE_COOLDOWN) / LOOP + 8
    assert np.allclose(j, np.round(j), atol=1e-9)
    counts = {v: int((np.round(j) == v).sum()) for v in (-1, 0, 1, 2)}
    assert sum(counts.values()) == B
    if jitter:
        assert all(60 <= c <= 140 for c in counts.values()), counts  # uniform: 100 each
    else:
        assert counts[0] == B


def _duel(batch, **switches):
    """Two marines 5 apart, both ready, both attacking: 8 hits of 6 kill either (45 hp)."""
    env = placed(
        spec([("marine", 1)], [("marine", 1)], opponent="attack_move", unit_separation=False, **switches),
        [[10, 16], [15, 16]],
        batch=batch,
    )
    done = np.zeros(batch, bool)
    won = np.zeros(batch, bool)
    lost = np.zeros(batch, bool)
    while not done.all():
        res = env.step(np.full((batch, 1), N_BASIC_ACTIONS))
        ending = res.done & ~done
        won |= ending & res.won
        lost |= ending & res.terminated & ~res.won & env.alive[:, 1]
        done |= res.done
    return won, lost


def test_simultaneous_resolution_makes_a_fair_duel_a_draw():
    won, lost = _duel(64, cooldown_jitter=False, random_unit_order=False)
    assert not won.any() and not lost.any()


def test_in_a_random_unit_order_the_first_to_land_the_last_shot_wins_and_the_loser_does_not_fire():
    # the 8th shots come in the same loop; whoever acts first kills, and the dead marine's shot
    # never happens, so every duel has a winner, each side about half of the time
    won, lost = _duel(400, cooldown_jitter=False, random_unit_order=True)
    assert (won | lost).all() and not (won & lost).any()
    assert 0.4 <= won.mean() <= 0.6


def _medivac_beside_a_hit_marine(marine_hp, batch=1, random_order=False):
    """Agents: a marine at marine_hp (stopped) and a medivac healing it; an enemy marine 4 away
    shoots the agents' marine (6 damage) at loop 0 and not again within the step (0.61 s)."""
    env = placed(
        spec(
            [("marine", 1), ("medivac", 1)],
            [("marine", 1)],
            cooldown_jitter=False,
            random_unit_order=random_order,
            unit_separation=False,
        ),
        [[10, 16], [7, 16], [14, 16]],
        batch=batch,
        hp=[marine_hp, 150, 45],
    )
    env.step(np.tile([[STOP, N_BASIC_ACTIONS + 0]], (batch, 1)))  # medivac slot 0: the marine
    return env


def test_a_heal_never_lands_on_a_marine_killed_in_the_same_loop():
    env = _medivac_beside_a_hit_marine(5.8)  # 5.8 - 6 < 0: dead, the heal comes too late
    assert not env.alive[0, 0] and env.hp[0, 0] == 0.0
    env = _medivac_beside_a_hit_marine(6.5)  # 0.5 left, then 8 loops of 12.6 hp/s
    assert env.alive[0, 0] and env.hp[0, 0] == pytest.approx(0.5 + 8 * 12.6 * LOOP)


def test_in_a_random_unit_order_a_heal_that_comes_first_saves_the_marine():
    # loop 0: if the medivac acts before the enemy (half of the copies), 5.8 + 0.5625 - 6 > 0
    env = _medivac_beside_a_hit_marine(5.8, batch=400, random_order=True)
    assert 0.4 <= env.alive[:, 0].mean() <= 0.6
    survivors = env.alive[:, 0]
    assert np.allclose(env.hp[survivors, 0], 5.8 + 12.6 * LOOP - 6 + 7 * 12.6 * LOOP)


def _play_random(env, steps, rng):
    trace = []
    for _ in range(steps):
        res = env.step(random_legal(env.last_obs, rng))
        trace.append(np.concatenate([env.pos.ravel(), env.hp.ravel(), res.reward]))
    return np.array(trace)


def test_randomness_is_determined_by_the_seed_and_each_copy_has_its_own_stream():
    a = CombatEnv("3s5z", batch_size=8, seed=5)
    b = CombatEnv("3s5z", batch_size=8, seed=5)
    c = CombatEnv("3s5z", batch_size=8, seed=6)
    for env in (a, b, c):
        env.reset()
    assert len(set(a.rng_state.tolist())) == 8  # one stream per copy
    ta, tb, tc = (_play_random(env, 60, np.random.default_rng(1)) for env in (a, b, c))
    assert np.array_equal(ta, tb) and not np.array_equal(ta, tc)


def test_the_same_actions_from_the_same_start_differ_only_by_the_random_streams():
    """Copies started from the same placement with the same orders part ways through the
    random streams alone (jitter and order), and do not without them."""
    for random_rules, expect_equal in ((True, False), (False, True)):
        env = placed(
            spec(
                [("marine", 3)],
                [("marine", 3)],
                opponent="attack_move",
                unit_separation=False,
                cooldown_jitter=random_rules,
                random_unit_order=random_rules,
            ),
            [[10, 15], [10, 16], [10, 17], [14, 15], [14, 16], [14, 17]],
            batch=16,
        )
        for _ in range(6):
            env.step(closest(env.last_obs, env.slot_entity))
        same = all(
            np.array_equal(env.hp[0], env.hp[k]) and np.array_equal(env.cooldown[0], env.cooldown[k]) for k in range(16)
        )
        assert same == expect_equal


def test_a_saved_state_with_its_streams_resumes_the_same_episodes():
    env = CombatEnv("8m", batch_size=4, seed=2)
    env.reset()
    rng = np.random.default_rng(0)
    _play_random(env, 25, rng)
    saved, generator = env.state_arrays(), env.rng.bit_generator.state
    ahead = _play_random(env, 40, np.random.default_rng(9))
    again = CombatEnv("8m", batch_size=4, seed=77)
    again.reset()
    again.load_state_arrays(saved)
    again.rng.bit_generator.state = generator
    assert np.array_equal(_play_random(again, 40, np.random.default_rng(9)), ahead)


def test_maps_without_randomness_draw_nothing_more_from_the_generator():
    """Episodes under the rules of checkpoints trained before the randomness start exactly where
    they started then: the generator gives the spawn positions and nothing else."""
    off = spec([("marine", 3)], [("marine", 3)], cooldown_jitter=False, random_unit_order=False)
    env = CombatEnv(off, batch_size=4, seed=3)
    env.reset()
    first = env.pos.copy()
    reference = np.random.Generator(np.random.PCG64(3))
    from mcrr_core.env.spawn import formation_offsets, spawn_positions

    expected = spawn_positions(
        reference, 4, formation_offsets(["marine"] * 3, 1.0), formation_offsets(["marine"] * 3, -1.0), 32.0, 32.0
    )
    assert np.array_equal(first, expected) and not env.rng_state.any()


@pytest.mark.parametrize("name", ["3m", "8m", "2s3z", "3s5z"])
def test_the_ai_against_itself_from_a_mirrored_start_without_randomness_always_draws(name):
    m = get_map(name)
    for collisions in (False, True):
        rules = dict(cooldown_jitter=False, random_unit_order=False, unit_separation=collisions)
        env = CombatEnv(
            replace(m, **rules), batch_size=64, seed=0, auto_reset=False, mirrored_start=True, agents_follow_ai=True
        )
        o = play_scripted(env, "ai", np.random.default_rng(0))
        assert not o.won.any() and not o.lost.any()
        assert np.allclose(o.health_removed, 1.0)  # both sides die in the same loop


@pytest.mark.parametrize("name", ["3m", "8m", "2s3z", "3s5z"])
def test_the_ai_against_itself_with_sc2s_randomness_wins_and_loses_about_half(name):
    env = CombatEnv(name, batch_size=256, seed=0, auto_reset=False, agents_follow_ai=True)
    o = play_scripted(env, "ai", np.random.default_rng(0))
    assert 0.35 <= o.won.mean() <= 0.65 and 0.35 <= o.lost.mean() <= 0.65


def test_mirrored_start_needs_the_same_units_on_both_sides():
    with pytest.raises(ValueError, match="mirrored_start: 5m_vs_6m has different units"):
        CombatEnv("5m_vs_6m", mirrored_start=True)
    env = CombatEnv("2s3z", batch_size=3, seed=1, mirrored_start=True)
    env.reset()
    n = env.n_agents
    assert np.array_equal(env.pos[:, n:, 0], 32.0 - env.pos[:, :n, 0])
    assert np.array_equal(env.pos[:, n:, 1], env.pos[:, :n, 1])


def test_play_json_prints_the_outcome_rates(capsys):
    from mcrr_core.cli import main

    assert (
        main(
            [
                "play",
                "3m",
                "--policy",
                "ai",
                "--episodes",
                "16",
                "--mirrored-start",
                "--no-cooldown-jitter",
                "--no-random-unit-order",
                "--json",
            ]
        )
        == 0
    )
    row = json.loads(capsys.readouterr().out)
    assert (row["win_rate"], row["loss_rate"], row["draw_rate"]) == (0.0, 0.0, 1.0)
    assert row["enemy_health_removed"] == pytest.approx(1.0) and row["return"] > 0
    assert row["rules"] == "cooldown jitter off, random unit order off"
    with pytest.raises(ValueError, match="agents_follow_ai"):
        play_scripted(CombatEnv("3m", auto_reset=False), "ai", np.random.default_rng(0))


def test_closest_keeps_its_target_while_it_can_attack_it():
    # the agent attacks the farther enemy (slot 1) first; the nearer one (slot 0) is then still
    # the closest, but the script keeps the target it had
    env = placed(
        spec([("marine", 1)], [("marine", 2)], unit_separation=False, cooldown_jitter=False, random_unit_order=False),
        [[10, 16], [13, 16], [15, 17]],
    )
    assert closest(env.last_obs, env.slot_entity)[0, 0] == N_BASIC_ACTIONS + 0
    obs = env.step(np.array([[N_BASIC_ACTIONS + 1]])).obs
    assert closest(obs, env.slot_entity)[0, 0] == N_BASIC_ACTIONS + 1
    obs = env.step(np.array([[STOP]])).obs  # no target last step: the closest
    assert closest(obs, env.slot_entity)[0, 0] == N_BASIC_ACTIONS + 0


def test_a_checkpoint_config_without_the_rules_reads_the_rules_it_was_trained_with():
    run = {"source_tasks": ["5m"]}
    old = read_checkpoint_config({"run": run})  # no [env]
    collisions = read_checkpoint_config({"run": run, "env": {"unit_separation": True, "idle_agents_attack": False}})
    new = read_checkpoint_config({"run": run, "env": {"unit_separation": None, "cooldown_jitter": None}})
    switches = ("unit_separation", "cooldown_jitter", "random_unit_order", "idle_agents_attack")
    played = {
        k: [getattr(cfg.task_map("3m"), s) for s in switches]
        for k, cfg in (("old", old), ("collisions", collisions), ("new", new))
    }
    assert played == {
        "old": [False, False, False, False],
        "collisions": [True, False, False, False],
        "new": [True, True, True, False],
    }
    # a map file that turned collisions on itself kept them in the runs of that time
    sep = old.task_map("examples/maps/unit_separation.toml:5m_sep")
    assert (sep.unit_separation, sep.cooldown_jitter, sep.random_unit_order) == (True, False, False)
