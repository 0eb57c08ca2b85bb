"""The batched, seeded, SMAC-compatible combat environment.

    env = CombatEnv("2s3z", batch_size=64, seed=0)
    obs = env.reset()                       # Observation of all copies
    res = env.step(actions)                 # actions [B, N] int, legal per obs.avail_actions
    res.obs, res.reward, res.terminated, res.truncated, res.won, res.final_obs

Finished copies reset automatically (auto_reset=True): `res.obs` then holds the first
observation of the new episode for those rows and `res.final_obs` the last observation of the
finished one (needed to bootstrap through a time-out, which is a truncation, not a terminal).
Everything is arrays over the batch; the inner loops are compiled (kernels.py).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import kernels
from .kernel_args import SimState, StepOutputs, StepRules, UnitTable
from .layout import ENTITY_DIM, MOVE_DIM, OWN_DIM, PREV_ACTION_DIM, STATE_ENTITY_DIM, STATE_ENV_DIM
from .maps import MapSpec, get_map
from .spawn import formation_offsets, mirror_enemies, spawn_positions
from .units import Rules, unit_arrays


@dataclass
class Observation:
    """What the agents see and the mixer's state, for B copies (shapes in layout.py)."""

    obs_move: np.ndarray  # [B, N, MOVE_DIM] float32
    obs_own: np.ndarray  # [B, N, OWN_DIM]
    obs_entities: np.ndarray  # [B, N, E, ENTITY_DIM]
    obs_entity_mask: np.ndarray  # [B, N, E] bool
    avail_actions: np.ndarray  # [B, N, 6 + S] bool
    prev_action: np.ndarray  # [B, N, PREV_ACTION_DIM]
    state_env: np.ndarray  # [B, STATE_ENV_DIM]
    state_ally: np.ndarray  # [B, N, STATE_ENTITY_DIM]
    state_enemy: np.ndarray  # [B, M, STATE_ENTITY_DIM]
    ally_alive: np.ndarray  # [B, N] bool
    enemy_alive: np.ndarray  # [B, M] bool

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def copy(self) -> Observation:
        return Observation(**{k: v.copy() for k, v in self.arrays().items()})


@dataclass
class StepResult:
    obs: Observation  # after the step (after auto-reset for finished copies)
    reward: np.ndarray  # [B] float32, SMAC-normalised (a perfect episode sums to 20)
    terminated: np.ndarray  # [B] bool: win, loss or draw (no bootstrapping)
    truncated: np.ndarray  # [B] bool: step limit reached (bootstrap from final_obs)
    won: np.ndarray  # [B] bool (battle_won)
    dead_allies: np.ndarray  # [B] int
    dead_enemies: np.ndarray  # [B] int
    episode_return: np.ndarray  # [B] float: return of the episode that just ended (done rows)
    episode_length: np.ndarray  # [B] int: its length in steps (done rows)
    final_obs: Observation | None  # last observation of finished episodes (None if none ended)

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class CombatEnv:
    """B copies of one map. mirrored_start: the enemies start at the mirror image of the agents'
    positions (maps with the same units on both sides). agents_follow_ai: the built-in AI plays
    the agents' side too, with the map's policy and clock (the actions passed to step() are then
    only checked and recorded), as `mcrr play --policy ai` does."""

    def __init__(
        self,
        map_name: str | MapSpec,
        batch_size: int = 1,
        seed: int = 0,
        auto_reset: bool = True,
        check_actions: bool = True,
        rules: Rules = Rules(),
        mirrored_start: bool = False,
        agents_follow_ai: bool = False,
    ):
        self.map = get_map(map_name)
        self.rules = rules
        self.batch_size = B = int(batch_size)
        if B < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {batch_size}")
        self.auto_reset = auto_reset
        self.check_actions = check_actions
        m = self.map
        self.n_agents = N = m.n_agents
        self.n_enemies = M = m.n_enemies
        self.n_units = U = N + M
        self.n_entities = E = N - 1 + M
        self.n_target_slots = S = m.n_target_slots
        self.n_actions = 6 + S
        self.limit = m.limit
        self.unit_names = m.ally_units + m.enemy_units
        self.units = unit_arrays(self.unit_names, [0] * N + [1] * M)
        if mirrored_start and m.ally_units != m.enemy_units:
            raise ValueError(
                f"mirrored_start: {m.name} has different units on the two sides "
                f"({m.describe_side('allies')} vs {m.describe_side('enemies')})"
            )
        self.mirrored_start = mirrored_start
        self.agents_follow_ai = bool(agents_follow_ai)
        # entity e of agent i -> unit index (other agents in order, then enemies)
        self.entity_unit = np.array(
            [[k for k in range(N) if k != i] + list(range(N, U)) for i in range(N)], dtype=np.int64
        ).reshape(N, E)
        # target slot j of agent i -> unit index (-1: none): enemies, or allies for a medivac
        self.slot_unit = np.full((N, S), -1, dtype=np.int64)
        for i in range(N):
            if self.units.healer[i]:
                self.slot_unit[i, :N] = np.arange(N)
                self.slot_unit[i, i] = -1
            else:
                self.slot_unit[i, :M] = np.arange(N, U)
        self.slot_entity = np.full((N, S), -1, dtype=np.int64)
        for i in range(N):
            for j in range(S):
                v = self.slot_unit[i, j]
                if v >= 0:
                    self.slot_entity[i, j] = int(np.nonzero(self.entity_unit[i] == v)[0][0])
        self._ally_offsets = formation_offsets(m.ally_units, +1.0)
        self._enemy_offsets = formation_offsets(m.enemy_units, -1.0)
        self._max_reward = (
            M * rules.reward_death_value
            + rules.reward_win
            + float((self.units.hp_max[N:] + self.units.shield_max[N:]).sum())
        )
        self._reward_scale = rules.reward_scale_rate / self._max_reward
        # mutable state, arrays over the batch
        self.pos = np.zeros((B, U, 2))
        self.hp = np.zeros((B, U))
        self.shield = np.zeros((B, U))
        self.energy = np.zeros((B, U))
        self.cooldown = np.zeros((B, U))
        self.alive = np.zeros((B, U), dtype=np.bool_)
        self.since_damage = np.zeros((B, U))
        self.order = np.zeros((B, U), dtype=np.int64)
        self.target = np.full((B, U), -1, dtype=np.int64)
        self.move_point = np.zeros((B, U, 2))
        self.steps = np.zeros(B, dtype=np.int64)
        self.last_action = np.full((B, N), -1, dtype=np.int64)
        self.rng_state = np.zeros(B, dtype=np.int64)  # each copy's random stream (kernels.py)
        self.episode_return = np.zeros(B)
        self._draws_randomness = m.cooldown_jitter or m.random_unit_order
        u = self.units
        # the kernels' argument bundles (kernel_args.py); they hold the arrays above, not copies
        self._unit_table = UnitTable(
            type_id=u.type_id,
            hp_max=u.hp_max,
            shield_max=u.shield_max,
            armor=u.armor,
            armored=u.armored,
            bio=u.bio,
            air=u.air,
            hits_air=u.hits_air,
            damage=u.damage,
            bonus_vs_armored=u.bonus_vs_armored,
            hits=u.hits,
            weapon_cooldown=u.cooldown,
            weapon_range=u.weapon_range,
            speed=u.speed,
            radius=u.radius,
            healer=u.healer,
            heal_rate=u.heal_rate,
            heal_hp_per_energy=u.heal_hp_per_energy,
            energy_max=u.energy_max,
            energy_regen=u.energy_regen,
        )
        self._sim_state = SimState(
            pos=self.pos,
            hp=self.hp,
            shield=self.shield,
            energy=self.energy,
            cooldown=self.cooldown,
            alive=self.alive,
            since_damage=self.since_damage,
            order=self.order,
            target=self.target,
            move_point=self.move_point,
            steps=self.steps,
            last_action=self.last_action,
            rng=self.rng_state.view(np.uint64),
        )
        self._step_rules = StepRules(
            destination=np.array([m.width / 4, m.height / 2]),  # the agents' spawn centre
            agent_destination=np.array([3 * m.width / 4, m.height / 2]),  # the enemies'
            hold_position=m.opponent == "hold_position",
            chase_by_moving=m.opponent == "smax_heuristic",
            opponent_period=1 if m.opponent_decides == "loop" else rules.loops_per_step,
            agents_follow_ai=bool(agents_follow_ai),
            idle_agents_attack=m.idle_agents_attack,
            unit_separation=m.unit_separation,
            cooldown_jitter=m.cooldown_jitter,
            random_unit_order=m.random_unit_order,
            width=m.width,
            height=m.height,
            limit=self.limit,
            loops_per_step=rules.loops_per_step,
            dt=rules.loop_seconds,
            sight=rules.sight_range,
            move_amount=rules.move_amount,
            shield_regen_delay=rules.shield_regen_delay,
            shield_regen_rate=rules.shield_regen_rate,
            min_damage=rules.min_damage,
            death_value=rules.reward_death_value,
            win_value=rules.reward_win,
            reward_scale=self._reward_scale,
        )
        self._outputs = StepOutputs(
            reward=np.zeros(B),
            terminated=np.zeros(B, np.bool_),
            truncated=np.zeros(B, np.bool_),
            won=np.zeros(B, np.bool_),
            dead_allies=np.zeros(B, np.int64),
            dead_enemies=np.zeros(B, np.int64),
            scratch_pos=np.zeros((B, U, 2)),
            unit_order=np.zeros((B, U), np.int64),
        )
        self._all_rows = np.ones(B, dtype=np.bool_)
        self._step_code = self._observe_code = None  # the kernels' machine code (kernels.compiled)
        self.seed(seed)
        self._obs: Observation | None = None

    # ------------------------------------------------------------------ set-up
    def seed(self, seed: int) -> None:
        self.rng = np.random.Generator(np.random.PCG64(seed))

    def _reset_rows(self, rows: np.ndarray) -> None:
        n = int(rows.sum())
        u = self.units
        start = spawn_positions(self.rng, n, self._ally_offsets, self._enemy_offsets, self.map.width, self.map.height)
        self.pos[rows] = mirror_enemies(start, self.n_agents, self.map.width) if self.mirrored_start else start
        if self._draws_randomness:  # maps without randomness leave the generator's stream as it was
            self.rng_state[rows] = self.rng.integers(0, 2**63 - 1, size=n, dtype=np.int64)
        self.hp[rows] = u.hp_max
        self.shield[rows] = u.shield_max
        self.energy[rows] = u.energy_start
        self.cooldown[rows] = 0.0
        self.alive[rows] = True
        self.since_damage[rows] = 0.0
        self.order[rows] = kernels.ORDER_NONE
        self.target[rows] = -1
        self.move_point[rows] = self.pos[rows]
        self.steps[rows] = 0
        self.last_action[rows] = -1
        self.episode_return[rows] = 0.0

    def reset(self, seed: int | None = None) -> Observation:
        if seed is not None:
            self.seed(seed)
        self._reset_rows(self._all_rows)
        self._obs = self._observe()
        return self._obs

    # ------------------------------------------------------------------ observe
    def _empty_obs(self) -> Observation:
        B, N, M, E, S = self.batch_size, self.n_agents, self.n_enemies, self.n_entities, self.n_target_slots
        f32 = np.float32
        return Observation(
            obs_move=np.zeros((B, N, MOVE_DIM), f32),
            obs_own=np.zeros((B, N, OWN_DIM), f32),
            obs_entities=np.zeros((B, N, E, ENTITY_DIM), f32),
            obs_entity_mask=np.zeros((B, N, E), np.bool_),
            avail_actions=np.zeros((B, N, 6 + S), np.bool_),
            prev_action=np.zeros((B, N, PREV_ACTION_DIM), f32),
            state_env=np.zeros((B, STATE_ENV_DIM), f32),
            state_ally=np.zeros((B, N, STATE_ENTITY_DIM), f32),
            state_enemy=np.zeros((B, M, STATE_ENTITY_DIM), f32),
            ally_alive=np.zeros((B, N), np.bool_),
            enemy_alive=np.zeros((B, M), np.bool_),
        )

    def _observe(self, rows: np.ndarray | None = None, into: Observation | None = None) -> Observation:
        obs = into if into is not None else self._empty_obs()
        if rows is None:
            rows = self._all_rows
        elif into is not None:
            for arr in obs.arrays().values():
                arr[rows] = 0
        r = self.rules
        args = (
            rows,
            self.n_agents,
            self.slot_unit,
            self.slot_entity,
            self.entity_unit,
            self._unit_table,
            self._sim_state,
            self.map.width,
            self.map.height,
            self.limit,
            r.sight_range,
            r.shoot_range,
            r.move_amount,
            obs.obs_move,
            obs.obs_own,
            obs.obs_entities,
            obs.obs_entity_mask,
            obs.avail_actions,
            obs.prev_action,
            obs.state_env,
            obs.state_ally,
            obs.state_enemy,
            obs.ally_alive,
            obs.enemy_alive,
        )
        if self._observe_code is None:
            self._observe_code = kernels.compiled(kernels.observe_kernel, *args)
        self._observe_code(*args)
        return obs

    @property
    def last_obs(self) -> Observation:
        if self._obs is None:
            raise RuntimeError("call reset() before reading observations")
        return self._obs

    # ------------------------------------------------------------------ step
    def _check(self, actions: np.ndarray) -> None:
        if actions.shape != (self.batch_size, self.n_agents):
            raise ValueError(f"actions: expected shape {(self.batch_size, self.n_agents)}, got {actions.shape}")
        if actions.min() < 0 or actions.max() >= self.n_actions:
            raise ValueError(
                f"actions: expected integers in [0, {self.n_actions}), got {actions.min()}..{actions.max()}"
            )
        legal = np.take_along_axis(self.last_obs.avail_actions, actions[..., None], axis=2)[..., 0]
        if not legal.all():
            b, i = map(int, np.argwhere(~legal)[0])
            avail = np.nonzero(self.last_obs.avail_actions[b, i])[0].tolist()
            raise ValueError(
                f"actions[{b}, {i}] = {int(actions[b, i])} is not available on {self.map.name}; available: {avail}"
            )

    def step(self, actions) -> StepResult:
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        if self.check_actions:
            self._check(actions)
        o = self._outputs
        args = (
            actions,
            self._all_rows,
            self.n_agents,
            self.slot_unit,
            self._unit_table,
            self._sim_state,
            self._step_rules,
            o,
        )
        if self._step_code is None:
            self._step_code = kernels.compiled(kernels.step_kernel, *args)
        self._step_code(*args)
        reward = o.reward.astype(np.float32)
        self.episode_return += o.reward
        done = o.terminated | o.truncated
        obs = self._observe()
        final_obs = None
        episode_return = self.episode_return.copy()
        episode_length = self.steps.copy()
        if self.auto_reset and done.any():
            final_obs = obs.copy()
            self._reset_rows(done)
            self._observe(done, into=obs)
        self._obs = obs
        return StepResult(
            obs=obs,
            reward=reward,
            terminated=o.terminated.copy(),
            truncated=o.truncated.copy(),
            won=o.won.copy(),
            dead_allies=o.dead_allies.copy(),
            dead_enemies=o.dead_enemies.copy(),
            episode_return=episode_return,
            episode_length=episode_length,
            final_obs=final_obs,
        )

    # ------------------------------------------------------------------ render and SMAC views
    def render_data(self) -> dict[str, np.ndarray]:
        """Everything a replay draws, copied: positions, health, shields, alive, targets, orders."""
        return dict(
            pos=self.pos.astype(np.float32),
            hp=self.hp.astype(np.float32),
            shield=self.shield.astype(np.float32),
            energy=self.energy.astype(np.float32),
            alive=self.alive.copy(),
            target=self.target.copy(),
            order=self.order.copy(),
            hp_max=self.units.hp_max.astype(np.float32),
            shield_max=self.units.shield_max.astype(np.float32),
            type_id=self.units.type_id.copy(),
            team=self.units.team.copy(),
        )

    STATE_FIELDS = (
        "pos",
        "hp",
        "shield",
        "energy",
        "cooldown",
        "alive",
        "since_damage",
        "order",
        "target",
        "move_point",
        "steps",
        "last_action",
        "rng_state",
        "episode_return",
    )

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The whole mutable simulation state, the copies' random streams included; with the
        generator's state (self.rng) it resumes a run exactly."""
        return {k: getattr(self, k).copy() for k in self.STATE_FIELDS}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore state_arrays(). A state without rng_state (a simulator without randomness
        draws nothing from it) leaves the copies' streams as they are."""
        for k in self.STATE_FIELDS:
            if k == "rng_state" and k not in arrays:
                continue
            getattr(self, k)[:] = arrays[k]
        self._obs = self._observe()

    def place(self, positions=None, **fields) -> Observation:
        """Set unit state by hand (scenarios, tests) and recompute observations.

        positions: [U, 2] or [B, U, 2]; fields: any of hp, shield, energy, cooldown, alive,
        since_damage as [U] or [B, U] arrays.
        """
        if positions is not None:
            self.pos[:] = np.asarray(positions, dtype=np.float64)
            self.move_point[:] = self.pos
        for name, value in fields.items():
            if name not in ("hp", "shield", "energy", "cooldown", "alive", "since_damage"):
                raise ValueError(f"place(): unknown field {name!r}")
            getattr(self, name)[:] = value
        self._obs = self._observe()
        return self._obs

    @property
    def max_reward(self) -> float:
        return self._max_reward

    @property
    def max_scaled_return(self) -> float:
        """The most an episode's scaled rewards can sum to (SMAC's reward_scale_rate, 20): every
        enemy's health and shield, every death value and the win. Shield regeneration and
        Medivac healing can add a little on maps that have them."""
        return self.rules.reward_scale_rate
