"""The simulator's numbers follow from the unit table (mcrr_core/env/units.toml; docs/simulator.md)."""

import math

import numpy as np
import pytest

from mcrr_core.env.combat_env import CombatEnv
from mcrr_core.env.layout import (
    ENT_HEALTH,
    ENTITY_DIM,
    MOVE_E,
    MOVE_N,
    N_BASIC_ACTIONS,
    OWN_DIM,
    STATE_ENTITY_DIM,
    STOP,
)
from mcrr_core.env.maps import MapError, MapSpec, get_map, load_map_file, maps_of_series, short_task_name
from mcrr_core.env.scripted import focus_fire, random_legal
from mcrr_core.env.smac_views import flat_obs, flat_state
from mcrr_core.env.units import UNIT_TYPES_DATA, Rules

STEP_SECONDS = 8 / 22.4
RULES = Rules()


def scenario(
    allies,
    enemies,
    positions,
    limit=100,
    opponent="hold_position",
    opponent_decides="loop",
    idle_agents_attack=False,
    unit_separation=False,
    cooldown_jitter=False,
    random_unit_order=False,
    **fields,
):
    """One copy with units placed by hand. SC2's randomness and collisions are off unless asked for:
    the hand-computed numbers below follow from exact cooldowns and simultaneous resolution."""
    spec = MapSpec(
        name="test",
        series="test",
        allies=tuple(allies),
        enemies=tuple(enemies),
        limit=limit,
        opponent=opponent,
        opponent_decides=opponent_decides,
        idle_agents_attack=idle_agents_attack,
        unit_separation=unit_separation,
        cooldown_jitter=cooldown_jitter,
        random_unit_order=random_unit_order,
    )
    env = CombatEnv(spec, batch_size=1, seed=0, auto_reset=False)
    env.reset()
    env.place(np.array(positions, dtype=float), **fields)
    return env


def attack(env, agent_slots):
    """Actions [1, N]: agent i attacks slot agent_slots[i] (None = stop)."""
    return np.array([[STOP if s is None else N_BASIC_ACTIONS + s for s in agent_slots]])


def test_marine_duel_lasts_eight_hits():
    # both fire at once: 45 hp / 6 damage = 8 hits, 7 cooldowns of 0.61 s = 4.27 s ~ 12 steps
    env = scenario([("marine", 1)], [("marine", 1)], [[10, 16], [15, 16]], opponent="attack_move")
    steps = 0
    while True:
        res = env.step(attack(env, [0]))
        steps += 1
        if res.done[0]:
            break
    assert res.terminated[0] and not res.won[0]  # simultaneous deaths: a draw
    assert res.dead_allies[0] == 1 and res.dead_enemies[0] == 1
    expected_steps = math.ceil((7 * 0.61 / (1 / 22.4) + 1) / 8)  # loop of the 8th hit
    assert steps == expected_steps == 13
    assert abs(7 * 0.61 / STEP_SECONDS - 12) < 0.1


def test_shields_absorb_first_then_regenerate_after_delay():
    # a stalker shoots a zealot (13 damage, zealot is light: no bonus) once, then stops
    env = scenario([("stalker", 1)], [("zealot", 1)], [[10, 16], [15, 16]])
    env.step(attack(env, [0]))
    assert env.shield[0, 1] == pytest.approx(50 - 13)
    assert env.hp[0, 1] == pytest.approx(100)  # hp untouched while shields last
    shield_after_hit = env.shield[0, 1]
    seconds = STEP_SECONDS
    history = []
    while seconds < 9.5:
        env.step(np.array([[STOP]]))
        seconds += STEP_SECONDS
        history.append((seconds, env.shield[0, 1]))
    for t, shield in history:
        if t < RULES.shield_regen_delay:
            assert shield == pytest.approx(shield_after_hit)
    final_t, final_shield = history[-1]
    regen_time = final_t - RULES.shield_regen_delay
    assert final_shield == pytest.approx(shield_after_hit + 2.8 * regen_time, abs=2.8 * 2 / 22.4)


def test_hit_that_breaks_shields_applies_armor_to_the_rest():
    env = scenario([("stalker", 1)], [("zealot", 1)], [[10, 16], [15, 16]], shield=[80, 11])
    env.step(attack(env, [0]))
    assert env.shield[0, 1] == 0
    assert env.hp[0, 1] == pytest.approx(100 - (13 - 11 - 1))  # 2 reach hp, minus 1 armor


def test_armor_and_armored_bonus():
    # marauder (10, +10 vs armored) shoots a stalker's shields: 20; marine (6) shoots a
    # marauder (armor 1): 5; marauder shoots a marine (armor 0): 10
    env = scenario(
        [("marauder", 1), ("marine", 1)], [("stalker", 1), ("marauder", 1)], [[10, 16], [10, 18], [15, 16], [15, 18]]
    )
    env.step(attack(env, [0, 1]))
    assert env.shield[0, 2] == pytest.approx(80 - 20)
    assert env.hp[0, 3] == pytest.approx(125 - (6 - 1))
    env = scenario([("marauder", 1)], [("marine", 1)], [[10, 16], [15, 16]])
    env.step(attack(env, [0]))
    assert env.hp[0, 1] == pytest.approx(45 - 10)


def test_minimum_damage_is_half_a_point():
    env = scenario([("marine", 1)], [("marauder", 1)], [[10, 16], [14, 16]])
    env.units.armor[1] = 10.0  # armor above the hit's damage
    env.step(attack(env, [0]))
    assert env.hp[0, 1] == pytest.approx(125 - 0.5)


def test_medivac_heals_at_its_rate_and_spends_energy():
    env = scenario([("marine", 1), ("medivac", 1)], [("marine", 1)], [[10, 16], [11, 16], [30, 30]], hp=[20, 150, 45])
    heal_slot = 0  # a medivac's slot j addresses ally j
    assert env.last_obs.avail_actions[0, 1, N_BASIC_ACTIONS + heal_slot]
    assert not env.last_obs.avail_actions[0, 1, N_BASIC_ACTIONS + 1]  # not itself
    energy_before = env.energy[0, 1]
    env.step(np.array([[STOP, N_BASIC_ACTIONS + heal_slot]]))
    healed = 12.6 * STEP_SECONDS
    assert env.hp[0, 0] == pytest.approx(20 + healed)
    assert env.energy[0, 1] == pytest.approx(energy_before - healed / 3 + 0.7875 * STEP_SECONDS)


def test_medivac_keeps_a_marine_alive_longer():
    def survival_steps(with_medivac: bool):
        allies = [("marine", 1), ("medivac", 1)]
        env = scenario(allies, [("marine", 1)], [[10, 16], [9.5, 16], [15, 16]], opponent="attack_move")
        heal = N_BASIC_ACTIONS + 0 if with_medivac else STOP
        for step in range(1, 60):
            env.step(np.array([[STOP, heal]]))
            if not env.alive[0, 0]:
                return step
        return 60

    # enemy marine: 6 / 0.61 = 9.8 hp/s against 12.6 hp/s of healing while energy lasts
    assert survival_steps(False) == 13
    assert survival_steps(True) > 13 + 50 / 3 * 3 / 12.6 / STEP_SECONDS


def test_zealot_walks_before_it_hits():
    env = scenario([("zealot", 1)], [("marine", 1)], [[10, 16], [15, 16]])
    reach = 0.1 + 0.5 + 0.375
    x_before = env.pos[0, 0, 0]
    env.step(attack(env, [0]))
    assert env.pos[0, 0, 0] == pytest.approx(x_before + 3.15 * STEP_SECONDS)
    assert env.hp[0, 1] == 45  # still walking: no hit yet
    for _ in range(5):
        env.step(attack(env, [0]))
    assert 15 - env.pos[0, 0, 0] == pytest.approx(reach, abs=1e-3)
    assert env.hp[0, 1] < 45 and (45 - env.hp[0, 1]) % 16 == 0  # two hits of 8, marine armor 0


def test_agents_fire_only_when_ordered():
    env = scenario([("marine", 1)], [("marine", 1)], [[10, 16], [14, 16]])
    env.step(np.array([[STOP]]))
    assert env.hp[0, 1] == 45


def test_idle_agents_attack_fires_at_the_closest_enemy_in_range_without_moving():
    # enemies at 4 and 5 in range (reach 5 + 2 x 0.375), one at 7 beyond it; the AI holds fire
    # far away (hold_position, out of its range)
    env = scenario([("marine", 1)], [("marine", 3)], [[10, 16], [15, 16], [14, 16], [17, 16]], idle_agents_attack=True)
    env.step(np.array([[STOP]]))
    assert env.hp[0, 2] == 45 - 6 and env.hp[0, 1] == 45 and env.hp[0, 3] == 45  # closest: at 4
    assert env.pos[0, 0].tolist() == [10, 16]  # it never walks
    far = scenario([("marine", 1)], [("marine", 1)], [[10, 16], [17, 16]], idle_agents_attack=True)
    far.step(np.array([[STOP]]))
    assert far.hp[0, 1] == 45 and far.pos[0, 0].tolist() == [10, 16]


def test_idle_agents_attack_takes_a_new_target_when_the_old_one_dies_within_the_step():
    # both agents attack the enemy with 1 hp; agent 0 kills it in loop 0, agent 1's weapon is
    # ready only 0.2 s (4.5 loops) later, when its target is dead. Without idle_agents_attack it
    # waits for its next order; with it, it takes the other enemy, the closest one in range.
    for idle, second_hp in ((False, 45), (True, 45 - 6)):
        env = scenario(
            [("marine", 2)],
            [("marine", 2)],
            [[10, 16], [10, 17], [14, 16], [15, 16]],
            idle_agents_attack=idle,
            hp=[45, 45, 1, 45],
            cooldown=[0, 0.2, 0, 0],
        )
        env.step(attack(env, [0, 0]))
        assert not env.alive[0, 2]
        assert env.hp[0, 3] == second_hp


def test_unit_separation_pushes_overlapping_ground_units_apart_about_their_midpoint():
    # two stopped marines 0.2 apart (radii 0.375 each): with the field they end the step at least
    # 0.75 apart, moved equally along the line between them; without it they stay where they are
    start = [[10.0, 16.0], [10.2, 16.0], [25.0, 16.0]]
    for separation in (False, True):
        env = scenario([("marine", 2)], [("marine", 1)], start, unit_separation=separation)
        env.step(np.array([[STOP, STOP]]))
        a, b = env.pos[0, 0], env.pos[0, 1]
        if not separation:
            assert a.tolist() == start[0] and b.tolist() == start[1]
            continue
        assert np.linalg.norm(b - a) >= 2 * 0.375 - 1e-9
        assert (a + b) / 2 == pytest.approx([10.1, 16.0])
        assert a[1] == b[1] == 16.0


def test_unit_separation_leaves_air_units_alone():
    # a medivac flies over the marine it sits on; neither moves
    start = [[10.0, 16.0], [10.1, 16.0], [25.0, 16.0]]
    env = scenario([("marine", 1), ("medivac", 1)], [("marine", 1)], start, unit_separation=True)
    env.step(np.array([[STOP, STOP]]))
    assert env.pos[0, :2].tolist() == start[:2]


def test_attack_availability_alive_and_within_shoot_range():
    env = scenario(
        [("marine", 2)],
        [("marine", 3)],
        [[10, 16], [10, 18], [15.9, 16], [16.1, 16], [12, 18]],
        alive=[True, True, True, True, False],
    )
    avail = env.last_obs.avail_actions[0]
    assert avail[0, N_BASIC_ACTIONS + 0]  # 5.9 away
    assert not avail[0, N_BASIC_ACTIONS + 1]  # 6.1 away
    assert not avail[1, N_BASIC_ACTIONS + 2]  # dead
    assert not avail[0, 0]  # no-op only for the dead


def test_dead_agent_has_only_noop_and_zero_observation():
    env = scenario([("marine", 2)], [("marine", 1)], [[10, 16], [11, 16], [14, 16]], alive=[True, False, True])
    obs = env.last_obs
    assert obs.avail_actions[0, 1].tolist() == [True] + [False] * (obs.avail_actions.shape[2] - 1)
    for arr in (obs.obs_move, obs.obs_own, obs.obs_entities, obs.obs_entity_mask):
        assert not arr[0, 1].any()
    assert not obs.obs_entities[0, 0, 0].any() and not obs.obs_entity_mask[0, 0, 0]  # dead ally unseen
    assert not obs.state_ally[0, 1].any() and not obs.ally_alive[0, 1]


def test_observation_zero_beyond_sight_range():
    env = scenario([("marine", 1)], [("marine", 2)], [[10, 16], [18.9, 16], [19.1, 16]])
    obs = env.last_obs
    assert obs.obs_entity_mask[0, 0].tolist() == [True, False]
    assert obs.obs_entities[0, 0, 0, ENT_HEALTH] == 1.0
    assert not obs.obs_entities[0, 0, 1].any()


@pytest.mark.parametrize("name", ["3m", "10m_vs_12m", "2s3z", "MMM2"])
def test_feature_widths_are_the_same_on_every_map(name):
    env = CombatEnv(name, batch_size=2, seed=0)
    obs = env.reset()
    N, M = env.n_agents, env.n_enemies
    assert obs.obs_entities.shape == (2, N, N - 1 + M, ENTITY_DIM)
    assert obs.obs_own.shape == (2, N, OWN_DIM)
    assert obs.state_ally.shape[-1] == obs.state_enemy.shape[-1] == STATE_ENTITY_DIM
    assert flat_obs(obs, N).shape == (2, N, 4 + (N - 1 + M) * 11 + OWN_DIM)
    assert flat_state(obs).shape == (2, N * STATE_ENTITY_DIM + M * (STATE_ENTITY_DIM - 1))


def test_medivac_maps_have_max_slots():
    env = CombatEnv("MMM2", batch_size=1)
    assert env.n_target_slots == max(10, 12) and env.n_actions == 6 + 12
    assert CombatEnv("MMM0", batch_size=1).n_target_slots == 8
    assert CombatEnv("3m", batch_size=1).n_actions == 9


def test_win_that_removes_all_enemy_health_and_shields_scores_exactly_20():
    env = scenario([("stalker", 3)], [("zealot", 1)], [[10, 15], [10, 16], [10, 17], [14, 16]])
    total = 0.0
    while True:
        res = env.step(attack(env, [0, 0, 0]))
        total += float(res.reward[0])
        if res.done[0]:
            break
    assert res.won[0] and res.terminated[0] and not res.truncated[0]
    assert total == pytest.approx(20.0, abs=1e-6)
    assert env.max_reward == 10 + 200 + 100 + 50
    assert env.max_scaled_return == 20.0  # the bound that flags diverging values


def test_time_out_is_a_truncation():
    env = scenario([("marine", 1)], [("marine", 1)], [[5, 16], [28, 16]], limit=7)
    for _ in range(7):
        res = env.step(np.array([[STOP]]))
    assert res.truncated[0] and not res.terminated[0] and not res.won[0]


def test_auto_reset_returns_final_observation():
    env = CombatEnv(
        MapSpec(
            name="t", series="t", allies=(("marine", 1),), enemies=(("marine", 1),), limit=3, opponent="hold_position"
        ),
        batch_size=2,
        seed=0,
    )
    env.reset()
    for _ in range(3):
        res = env.step(np.full((2, 1), STOP))
    assert res.truncated.all() and res.final_obs is not None
    assert (res.final_obs.state_env == 1.0).all() and (res.obs.state_env == 0.0).all()
    assert (res.episode_length == 3).all() and (env.steps == 0).all()


def rollout(seed, name="2s3z", steps=40):
    env = CombatEnv(name, batch_size=3, seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(steps):
        res = env.step(random_legal(env.last_obs, rng))
        frames.append(np.concatenate([res.obs.obs_entities.ravel(), res.reward]))
    return np.concatenate(frames)


def test_determinism_under_a_seed():
    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


@pytest.mark.parametrize("series", ["SZ", "M", "MMM"])
def test_every_map_of_every_series_runs_an_episode_to_the_end(series):
    maps = maps_of_series(series)
    assert len(maps) == {"SZ": 9, "M": 16, "MMM": 8}[series]
    for spec in maps:
        env = CombatEnv(spec.name, batch_size=2, seed=1)
        env.reset()
        rng = np.random.default_rng(0)
        finished = np.zeros(2, bool)
        for _ in range(spec.limit):
            res = env.step(random_legal(env.last_obs, rng))
            finished |= res.done
            if finished.all():
                break
        assert finished.all(), spec.name


def test_scripted_focus_fire_beats_random():
    def mean_return(policy):
        env = CombatEnv("3m", batch_size=16, seed=0)
        env.reset()
        rng = np.random.default_rng(0)
        returns = []
        while len(returns) < 32:
            obs = env.last_obs
            a = focus_fire(obs, env.slot_entity) if policy == "ff" else random_legal(obs, rng)
            res = env.step(a)
            returns += list(res.episode_return[res.done])
        return np.mean(returns)

    assert mean_return("ff") > 2 * mean_return("random")


def test_opponent_clock_loop_reacts_within_a_step_step_waits_for_the_next():
    # An enemy walks west toward the agents' side; an agent off its path comes into sight
    # (9) a few loops into the step. Deciding every loop, the enemy turns toward it at once;
    # deciding every step, it walks straight on until the step ends, like an agent would.
    start = [[12.0, 21.0], [20.0, 16.0]]  # 9.43 apart, 8.5 after one step west
    y_after = {}
    for clock in ("loop", "step"):
        env = scenario([("marine", 1)], [("marine", 1)], start, opponent="attack_move", opponent_decides=clock)
        env.step(np.array([[STOP]]))
        y_after[clock] = env.pos[0, 1, 1]
        assert env.pos[0, 1, 0] < 20.0  # it walked west either way
    assert y_after["step"] == pytest.approx(16.0)
    assert y_after["loop"] > 16.0 + 0.1


def test_attack_move_fires_on_arrival_smax_heuristic_only_after_deciding_again():
    # the enemy sees the agent 6.5 away (beyond its reach 5 + 2 x 0.375 = 5.75)
    hp_after = {}
    for opponent, clock in (("attack_move", "loop"), ("smax_heuristic", "loop"), ("smax_heuristic", "step")):
        env = scenario(
            [("marine", 1)], [("marine", 1)], [[10, 16], [16.5, 16]], opponent=opponent, opponent_decides=clock
        )
        env.step(np.array([[STOP]]))
        hp_after[opponent, clock] = env.hp[0, 0]
        assert env.pos[0, 1, 0] < 16.5 - 0.7  # it closed in either way
    assert hp_after["attack_move", "loop"] == pytest.approx(45 - 6)
    assert hp_after["smax_heuristic", "loop"] == pytest.approx(45 - 6)  # next loop finds it in range
    assert hp_after["smax_heuristic", "step"] == pytest.approx(45)  # walked the whole step


def test_closest_script_attacks_the_closest_enemy_in_range_else_walks_toward_it():
    from mcrr_core.env.scripted import closest

    # agent at (10, 16); enemies at 5.5 (north-east) and 4.0 (east): attack the one at 4.0
    env = scenario([("marine", 1)], [("marine", 2)], [[10, 16], [13.9, 19.9], [14, 16]])
    assert closest(env.last_obs, env.slot_entity).tolist() == [[N_BASIC_ACTIONS + 1]]
    # only one enemy, in sight (8 north) but out of shoot range: walk north toward it
    env = scenario([("marine", 1)], [("marine", 1)], [[10, 16], [10, 24]])
    assert closest(env.last_obs, env.slot_entity).tolist() == [[MOVE_N]]
    # the hold script stops there instead, and still attacks what is in range
    assert closest(env.last_obs, env.slot_entity, hold_in_sight=True).tolist() == [[STOP]]
    env = scenario([("marine", 1)], [("marine", 2)], [[10, 16], [13.9, 19.9], [14, 16]])
    assert closest(env.last_obs, env.slot_entity, hold_in_sight=True).tolist() == [[N_BASIC_ACTIONS + 1]]


def test_illegal_action_is_refused_clearly():
    env = scenario([("marine", 1)], [("marine", 1)], [[5, 16], [28, 16]])
    with pytest.raises(ValueError, match=r"actions\[0, 0\] = 6 is not available"):
        env.step(np.array([[6]]))


_TWO_MARINES = "[maps.x]\nallies = { marine = 2 }\nenemies = { marine = 2 }\nlimit = 60\n"

# (text of a map file, the one-line error it must give)
MALFORMED_MAP_FILES = [
    (
        '[maps.x]\nallies = { marine = 2 }\nenemies = { marine = 2 }\nlimit = "soon"\n',
        r"bad.toml: maps.x.limit: expected a positive integer",
    ),
    (
        "[maps.x]\nallies = { hydralisk = 2 }\nenemies = { marine = 2 }\nlimit = 60\n",
        r"maps.x.allies.hydralisk: unknown unit type",
    ),
    ("[maps.x]\nallies = { marine = 2 }\nlimit = 60\n", r"maps.x.enemies: missing required field"),
    (_TWO_MARINES + 'opponent_decides = "tick"\n', r"maps.x.opponent_decides: expected one of loop, step, got 'tick'"),
    (_TWO_MARINES + "idle_agents_attack = 1\n", r"maps.x.idle_agents_attack: expected true or false, got 1"),
    (_TWO_MARINES + 'unit_separation = "yes"\n', r"maps.x.unit_separation: expected true or false, got 'yes'"),
    ("[maps.x\n", r"bad.toml: not valid TOML"),
]


def test_unknown_map_names_it():
    with pytest.raises(MapError, match="unknown map 'nosuch'"):
        get_map("nosuch")


@pytest.mark.parametrize("text, error", MALFORMED_MAP_FILES)
def test_malformed_map_file_names_file_and_field(tmp_path, text, error):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(MapError, match=error):
        load_map_file(bad)


def test_user_map_file_by_path_and_by_search_path(tmp_path, monkeypatch):
    f = tmp_path / "mine.toml"
    f.write_text('series = "custom"\n[maps.4m_vs_2z]\nallies = { marine = 4 }\nenemies = { zealot = 2 }\nlimit = 80\n')
    spec = get_map(str(f))
    assert (spec.n_agents, spec.n_enemies, spec.limit) == (4, 2, 80)
    monkeypatch.setenv("MCRR_MAP_PATH", str(tmp_path))
    assert get_map("4m_vs_2z").enemy_units == ["zealot", "zealot"]
    env = CombatEnv("4m_vs_2z", batch_size=1)
    env.reset()
    assert env.step(np.full((1, 4), MOVE_E)).reward.shape == (1,)


def test_unit_table_matches_spec():
    z = UNIT_TYPES_DATA["zealot"]
    assert (z.hp, z.shield, z.armor, z.damage, z.hits, z.cooldown) == (100, 50, 1, 8, 2, 0.86)
    assert UNIT_TYPES_DATA["stalker"].bonus_vs_armored == 5


def test_play_many_episodes_reports_rates_and_clock(capsys):
    from mcrr_core.cli import main

    assert main(["play", "3m", "--policy", "closest", "--episodes", "8", "--opponent-decides", "step"]) == 0
    out = capsys.readouterr().out
    assert "deciding every step" in out
    rate = float(out.split("win rate ")[1].split(",")[0])
    assert 0.0 <= rate <= 1.0 and "8 episodes" in out
    assert main(["play", "3m", "--policy", "random"]) == 0
    out = capsys.readouterr().out
    assert any(w in out for w in ("won after", "lost after", "time-out after"))


def test_example_maps_load_with_their_switches():
    from pathlib import Path

    folder = Path(__file__).resolve().parent.parent / "examples" / "maps"
    spec = get_map(f"{folder / 'smax_opponent.toml'}:5m_vs_6m_smax")
    assert (spec.n_agents, spec.n_enemies, spec.series) == (5, 6, "M")
    assert (spec.opponent, spec.opponent_decides, spec.paper_role) == ("smax_heuristic", "step", None)
    for name in ("5m", "5m_vs_6m", "8m_vs_9m", "10m_vs_11m"):  # the M source tasks with collisions
        spec = get_map(f"{folder / 'unit_separation.toml'}:{name}_sep")
        paper = get_map(name)
        assert (spec.allies, spec.enemies, spec.limit, spec.opponent, spec.difficulty) == (
            paper.allies,
            paper.enemies,
            paper.limit,
            paper.opponent,
            paper.difficulty,
        )
        # collisions are the maps' default, so the file's maps play the paper maps' game; the file
        # sets the switch itself, which a run read under LEGACY_ENV keeps (test_sc2_rules.py)
        assert spec.unit_separation and paper.unit_separation and spec.paper_role is None
        assert spec.set_fields == ("unit_separation",) and paper.set_fields == ()
        assert spec.game() == paper.game() and spec.describe_rules() == paper.describe_rules() == "-"
        assert short_task_name(f"{folder / 'unit_separation.toml'}:{name}_sep") == f"{name}_sep"
        assert short_task_name(name) == name
    smax = get_map(f"{folder / 'smax_opponent.toml'}:5m_vs_6m_smax")
    assert smax.describe_rules() == "opponent smax_heuristic, opponent decides every step"
