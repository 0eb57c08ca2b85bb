"""Compiled inner loops of the batched combat simulator (numba, no Python in the hot path).

Why numba: one env step is 8 game loops of target choice, movement, fire, damage, healing and
regeneration for every unit of every copy. Expressed as whole-array NumPy operations that is a
few hundred small array calls per step, which caps batch-1 speed far below the target; compiled
loops over (copy, loop, unit) cost microseconds. numba already comes with umap-learn.

Unit index u: agents 0..N-1, enemies N..U-1. State arrays are [B, U] (positions [B, U, 2]).
Orders: ORDER_NONE (dead or idle), ORDER_STOP, ORDER_MOVE (to move_point), ORDER_ATTACK and
ORDER_HEAL (on unit target[b, u]). A stopped unit with a target (idle agents that acquire one,
see _idle_agents_acquire) fires at it while it stays in weapon range and never moves.
The kernels take the argument bundles of kernel_args.py. SC2's randomness (cooldown jitter, a
random unit order per game loop) draws from each copy's own stream, state.rng [B], which
CombatEnv seeds at every episode start from its seeded generator.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, typeof

ORDER_NONE, ORDER_STOP, ORDER_MOVE, ORDER_ATTACK, ORDER_HEAL = 0, 1, 2, 3, 4


def compiled(kernel, *args):
    """The machine code of `kernel` for the types of args, called with arguments of those types.

    numba's dispatcher types a namedtuple argument in Python on every call (about 0.1 ms for the
    bundles of kernel_args.py, as much as a whole batch-1 step); the compiled entry point skips
    that. Every later call must pass arguments of the same types (CombatEnv's arrays do)."""
    return kernel.compile(tuple(typeof(a) for a in args))


MOVE_DX = np.array([0.0, 0.0, 1.0, -1.0])  # north, south, east, west
MOVE_DY = np.array([1.0, -1.0, 0.0, 0.0])


@njit(cache=True, inline="always")
def _dist(pos, b, u, v):
    dx = pos[b, v, 0] - pos[b, u, 0]
    dy = pos[b, v, 1] - pos[b, u, 1]
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, inline="always")
def _in_reach(pos, b, u, v, weapon_range, radius):
    """Whether unit u's weapon reaches unit v (range between the units' edges)."""
    return _dist(pos, b, u, v) <= weapon_range[u] + radius[u] + radius[v]


@njit(cache=True, nogil=True)
def _closest_targets(b, u, lo, hi, pos, alive, air, hits_air, weapon_range, radius, sight):
    """(closest unit in weapon reach, closest unit within sight) among living units lo..hi-1
    that unit u's weapon can hit; -1 where none."""
    best_in_range = -1
    best_in_range_d = 1e30
    best_in_sight = -1
    best_in_sight_d = 1e30
    for v in range(lo, hi):
        if not alive[b, v] or (air[v] and not hits_air[u]):
            continue
        d = _dist(pos, b, u, v)
        if d <= weapon_range[u] + radius[u] + radius[v] and d < best_in_range_d:
            best_in_range_d = d
            best_in_range = v
        if d <= sight and d < best_in_sight_d:
            best_in_sight_d = d
            best_in_sight = v
    return best_in_range, best_in_sight


@njit(cache=True, nogil=True)
def _step_toward(new_pos, pos, b, u, tx, ty, max_step, width, height):
    dx = tx - pos[b, u, 0]
    dy = ty - pos[b, u, 1]
    d = math.sqrt(dx * dx + dy * dy)
    if d <= 1e-9:
        return
    s = min(max_step, d)
    new_pos[b, u, 0] = min(max(pos[b, u, 0] + dx / d * s, 0.0), width)
    new_pos[b, u, 1] = min(max(pos[b, u, 1] + dy / d * s, 0.0), height)


@njit(cache=True, nogil=True)
def _separate(b, pos, alive, air, radius, push, width, height):
    """Push overlapping living ground units apart (map field unit_separation, SC2's collision).

    Every pair of ground units (either side; air units such as medivacs fly over everything)
    closer than the sum of their radii moves apart along the line between them, each by half the
    overlap, all pairs from the same positions (one relaxation pass per game loop, so a dense
    clump settles over a few loops, as SC2's soft separation does). Coincident units part along
    x, the lower index to the west. push [B, U, 2] is working memory.
    """
    U = pos.shape[1]
    for u in range(U):
        push[b, u, 0] = 0.0
        push[b, u, 1] = 0.0
    for u in range(U):
        if not alive[b, u] or air[u]:
            continue
        for v in range(u + 1, U):
            if not alive[b, v] or air[v]:
                continue
            dx = pos[b, v, 0] - pos[b, u, 0]
            dy = pos[b, v, 1] - pos[b, u, 1]
            d = math.sqrt(dx * dx + dy * dy)
            overlap = radius[u] + radius[v] - d
            if overlap <= 0.0:
                continue
            if d <= 1e-9:
                dx, dy, d = 1.0, 0.0, 1.0
            half = 0.5 * overlap / d
            push[b, u, 0] -= dx * half
            push[b, u, 1] -= dy * half
            push[b, v, 0] += dx * half
            push[b, v, 1] += dy * half
    for u in range(U):
        if alive[b, u] and not air[u]:
            pos[b, u, 0] = min(max(pos[b, u, 0] + push[b, u, 0], 0.0), width)
            pos[b, u, 1] = min(max(pos[b, u, 1] + push[b, u, 1], 0.0), height)


@njit(cache=True, nogil=True)
def _defeated(alive, healer, b, lo, hi):
    """A side is defeated when none of its non-healer units lives (SMAC's only_medivac_left)."""
    for u in range(lo, hi):
        if alive[b, u] and not healer[u]:
            return False
    return True


@njit(cache=True, nogil=True)
def _ai_orders(
    b,
    lo,
    hi,
    olo,
    ohi,
    pos,
    hp,
    alive,
    order,
    target,
    move_point,
    hp_max,
    bio,
    air,
    hits_air,
    weapon_range,
    radius,
    healer,
    destination,
    sight,
    hold_position,
    chase_by_moving,
):
    """Scripted built-in AI, SMAC style, for the units lo..hi-1 against the units olo..ohi-1:
    attack-move toward `destination` (the other side's spawn centre).

    Combat units keep a target while it lives and stays in weapon range; otherwise they take the
    closest opposing unit in weapon range, else chase the closest one in sight, else walk to
    `destination` (with hold_position: stay, and only fire at units in weapon range; with
    chase_by_moving, SMAX's heuristic: walk toward the closest unit in sight with a move order,
    so the unit fires only after a later decision finds it in range).
    Medivacs go to and heal the most damaged friendly bio unit in sight, else
    follow their team's centroid.
    """
    for u in range(lo, hi):
        if not alive[b, u]:
            order[b, u] = ORDER_NONE
            target[b, u] = -1
            continue
        if healer[u]:
            best = -1
            best_frac = 1.0
            for v in range(lo, hi):
                if v == u or not alive[b, v] or not bio[v]:
                    continue
                frac = hp[b, v] / hp_max[v]
                if frac < best_frac and _dist(pos, b, u, v) <= sight:
                    best_frac = frac
                    best = v
            if best >= 0:
                order[b, u] = ORDER_HEAL
                target[b, u] = best
            else:
                cx = 0.0
                cy = 0.0
                n = 0
                for v in range(lo, hi):
                    if alive[b, v] and not healer[v]:
                        cx += pos[b, v, 0]
                        cy += pos[b, v, 1]
                        n += 1
                target[b, u] = -1
                if n == 0:
                    order[b, u] = ORDER_STOP
                else:
                    order[b, u] = ORDER_MOVE
                    move_point[b, u, 0] = cx / n
                    move_point[b, u, 1] = cy / n
            continue
        t = target[b, u]
        if t >= 0 and alive[b, t] and _in_reach(pos, b, u, t, weapon_range, radius):
            order[b, u] = ORDER_ATTACK
            continue
        best_in_range, best_in_sight = _closest_targets(
            b, u, olo, ohi, pos, alive, air, hits_air, weapon_range, radius, sight
        )
        if best_in_range >= 0:
            order[b, u] = ORDER_ATTACK
            target[b, u] = best_in_range
        elif hold_position:
            order[b, u] = ORDER_STOP
            target[b, u] = -1
        elif best_in_sight >= 0 and chase_by_moving:
            order[b, u] = ORDER_MOVE  # walk toward it; fire only once in range
            target[b, u] = -1
            move_point[b, u, 0] = pos[b, best_in_sight, 0]
            move_point[b, u, 1] = pos[b, best_in_sight, 1]
        elif best_in_sight >= 0:
            order[b, u] = ORDER_ATTACK  # attack-move: walk and fire on arrival
            target[b, u] = best_in_sight
        else:
            order[b, u] = ORDER_MOVE
            target[b, u] = -1
            move_point[b, u, 0] = destination[0]
            move_point[b, u, 1] = destination[1]


@njit(cache=True, nogil=True)
def _idle_agents_acquire(b, n_agents, pos, alive, order, target, air, hits_air, weapon_range, radius, healer):
    """SC2's auto-acquire for the agents' combat units (map field idle_agents_attack).

    An agent is idle when it was told to stop or its attack target died during the step; an idle
    agent without a living target in weapon range takes the closest enemy in weapon range
    (ORDER_STOP with a target: fire, never move). Medivacs are left out.
    """
    U = alive.shape[1]
    for i in range(n_agents):
        if not alive[b, i] or healer[i]:
            continue
        t = target[b, i]
        if order[b, i] == ORDER_ATTACK and (t < 0 or not alive[b, t]):
            order[b, i] = ORDER_STOP
            target[b, i] = -1
            t = -1
        if order[b, i] != ORDER_STOP:
            continue
        if t >= 0 and alive[b, t] and _in_reach(pos, b, i, t, weapon_range, radius):
            continue
        target[b, i] = _closest_targets(b, i, n_agents, U, pos, alive, air, hits_air, weapon_range, radius, -1.0)[0]


@njit(cache=True, nogil=True, inline="always")
def _next_random(rng, b):
    """The next 64 random bits of copy b's stream (splitmix64; rng [B] uint64 is its state)."""
    z = rng[b] + np.uint64(0x9E3779B97F4A7C15)
    rng[b] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True, inline="always")
def _random_below(rng, b, n):
    """A uniform integer in 0..n-1 from copy b's stream (n <= 2**10)."""
    return (np.int64(_next_random(rng, b) >> np.uint64(11)) * n) >> 53


@njit(cache=True, nogil=True)
def step_kernel(actions, active, n_agents, slot_unit, units, st, rules, out):
    """Advance every active copy by one env step (rules.loops_per_step game loops).

    actions [B, N] int64 must be legal (the Python wrapper checks on request); units, st, rules
    and out are the bundles of kernel_args.py. Per game loop: the built-in AI's orders (every
    rules.opponent_period loops; for the agents too with rules.agents_follow_ai), idle agents'
    targets (rules.idle_agents_attack, _idle_agents_acquire), every unit's step of movement (from
    the positions at the loop's start), shot or heal, then deaths, cooldowns, shield
    regeneration and medivac energy, then collisions (rules.unit_separation, _separate).

    Who acts when: with rules.random_unit_order the units act one after another in a fresh
    random order every loop, so a unit killed earlier in the loop (hp <= 0; removed at the loop's
    end) neither acts nor is shot again. Without it every unit fires at a target that was alive
    when the loop began (simultaneous resolution), and heals follow all shots. A heal never
    lands on a unit at 0 hp.
    Writes out.reward [B] (SMAC reward_only_positive, scaled), terminated/truncated/won [B] bool,
    dead_allies/dead_enemies [B] int64.
    """
    # the bundles' arrays as locals: the loops below index them directly
    pos, hp, shield, energy, cooldown, alive = st.pos, st.hp, st.shield, st.energy, st.cooldown, st.alive
    since_damage, order, target, move_point, rng = st.since_damage, st.order, st.target, st.move_point, st.rng
    hp_max, shield_max, armor, armored, bio = units.hp_max, units.shield_max, units.armor, units.armored, units.bio
    air, hits_air, damage, bonus_vs_armored, hits = (
        units.air,
        units.hits_air,
        units.damage,
        units.bonus_vs_armored,
        units.hits,
    )
    weapon_cooldown, weapon_range, speed, radius = (
        units.weapon_cooldown,
        units.weapon_range,
        units.speed,
        units.radius,
    )
    healer, heal_rate, heal_hp_per_energy = units.healer, units.heal_rate, units.heal_hp_per_energy
    energy_max, energy_regen = units.energy_max, units.energy_regen
    dt, width, height, min_damage = rules.dt, rules.width, rules.height, rules.min_damage
    sequential, jitter = rules.random_unit_order, rules.cooldown_jitter
    next_pos, unit_order = out.scratch_pos, out.unit_order
    B, U = hp.shape
    for b in range(B):
        out.reward[b] = 0.0
        out.terminated[b] = False
        out.truncated[b] = False
        out.won[b] = False
        if not active[b]:
            continue
        enemy_total_before = 0.0
        for u in range(n_agents, U):
            enemy_total_before += hp[b, u] + shield[b, u]
        alive_before_enemies = 0
        for u in range(n_agents, U):
            if alive[b, u]:
                alive_before_enemies += 1
        # --- the agents' orders hold for the whole step
        for i in range(n_agents):
            a = actions[b, i]
            st.last_action[b, i] = a
            if rules.agents_follow_ai:
                continue
            if not alive[b, i]:
                order[b, i] = ORDER_NONE
                target[b, i] = -1
            elif a == 1:
                order[b, i] = ORDER_STOP
                target[b, i] = -1
            elif 2 <= a <= 5:
                order[b, i] = ORDER_MOVE
                target[b, i] = -1
                move_point[b, i, 0] = pos[b, i, 0] + MOVE_DX[a - 2] * rules.move_amount
                move_point[b, i, 1] = pos[b, i, 1] + MOVE_DY[a - 2] * rules.move_amount
            elif a >= 6:
                target[b, i] = slot_unit[i, a - 6]
                order[b, i] = ORDER_HEAL if healer[i] else ORDER_ATTACK
            else:
                order[b, i] = ORDER_STOP
                target[b, i] = -1
        for _loop in range(rules.loops_per_step):
            if _loop % rules.opponent_period == 0:
                _ai_orders(
                    b,
                    n_agents,
                    U,
                    0,
                    n_agents,
                    pos,
                    hp,
                    alive,
                    order,
                    target,
                    move_point,
                    hp_max,
                    bio,
                    air,
                    hits_air,
                    weapon_range,
                    radius,
                    healer,
                    rules.destination,
                    rules.sight,
                    rules.hold_position,
                    rules.chase_by_moving,
                )
                if rules.agents_follow_ai:
                    _ai_orders(
                        b,
                        0,
                        n_agents,
                        n_agents,
                        U,
                        pos,
                        hp,
                        alive,
                        order,
                        target,
                        move_point,
                        hp_max,
                        bio,
                        air,
                        hits_air,
                        weapon_range,
                        radius,
                        healer,
                        rules.agent_destination,
                        rules.sight,
                        rules.hold_position,
                        rules.chase_by_moving,
                    )
            if rules.idle_agents_attack and not rules.agents_follow_ai:
                _idle_agents_acquire(
                    b, n_agents, pos, alive, order, target, air, hits_air, weapon_range, radius, healer
                )
            # --- this loop's order of the units: random, or every shot before every heal
            n_acting = 0
            if sequential:
                for k in range(U):  # Fisher-Yates shuffle of the units
                    unit_order[b, k] = k
                for k in range(U - 1, 0, -1):
                    j = _random_below(rng, b, k + 1)
                    tmp = unit_order[b, k]
                    unit_order[b, k] = unit_order[b, j]
                    unit_order[b, j] = tmp
                n_acting = U
            else:
                for heals in (False, True):
                    for u in range(U):
                        if (order[b, u] == ORDER_HEAL) == heals:
                            unit_order[b, n_acting] = u
                            n_acting += 1
            # --- movement from the positions at the start of the loop; shots and heals
            for u in range(U):
                next_pos[b, u, 0] = pos[b, u, 0]
                next_pos[b, u, 1] = pos[b, u, 1]
            for k in range(n_acting):
                u = unit_order[b, k]
                if not alive[b, u] or (sequential and hp[b, u] <= 0.0):  # dead, or killed earlier
                    continue
                o = order[b, u]
                if o == ORDER_MOVE:
                    _step_toward(
                        next_pos, pos, b, u, move_point[b, u, 0], move_point[b, u, 1], speed[u] * dt, width, height
                    )
                elif o == ORDER_ATTACK or o == ORDER_HEAL or o == ORDER_STOP:
                    t = target[b, u]
                    if t < 0 or not alive[b, t] or (sequential and hp[b, t] <= 0.0):
                        continue
                    if o == ORDER_HEAL and (hp[b, t] >= hp_max[t] or not bio[t] or hp[b, t] <= 0.0):
                        continue
                    d = _dist(pos, b, u, t)
                    reach = weapon_range[u] + radius[u] + radius[t]
                    if d > reach:
                        if o != ORDER_STOP:
                            _step_toward(
                                next_pos,
                                pos,
                                b,
                                u,
                                pos[b, t, 0],
                                pos[b, t, 1],
                                min(speed[u] * dt, d - reach + 1e-6),
                                width,
                                height,
                            )
                    elif o != ORDER_HEAL and cooldown[b, u] <= 0.0:
                        cooldown[b, u] += weapon_cooldown[u]
                        if jitter:  # SC2: each cooldown varies by -1..+2 game loops
                            cooldown[b, u] += (_random_below(rng, b, 4) - 1) * dt
                        per_hit = damage[u] + (bonus_vs_armored[u] if armored[t] else 0.0)
                        for _h in range(hits[u]):
                            absorbed = min(shield[b, t], per_hit)
                            shield[b, t] -= absorbed
                            rest = per_hit - absorbed
                            if rest > 0.0:
                                hp[b, t] -= max(rest - armor[t], min_damage)
                        since_damage[b, t] = 0.0
                    elif o == ORDER_HEAL and energy[b, u] > 0.0:
                        amount = min(heal_rate[u] * dt, hp_max[t] - hp[b, t], energy[b, u] * heal_hp_per_energy[u])
                        hp[b, t] += amount
                        energy[b, u] -= amount / heal_hp_per_energy[u]
            # --- apply movement, deaths, cooldowns, regeneration
            for u in range(U):
                if not alive[b, u]:
                    continue
                pos[b, u, 0] = next_pos[b, u, 0]
                pos[b, u, 1] = next_pos[b, u, 1]
                if hp[b, u] <= 0.0:
                    alive[b, u] = False
                    hp[b, u] = 0.0
                    shield[b, u] = 0.0
                    order[b, u] = ORDER_NONE
                    continue
                # cooldown counts down; a unit that could have fired keeps at most one loop of
                # credit, so continuous fire averages exactly one shot per weapon cooldown
                cooldown[b, u] = max(cooldown[b, u] - dt, -dt)
                if since_damage[b, u] >= rules.shield_regen_delay and shield[b, u] < shield_max[u]:
                    shield[b, u] = min(shield[b, u] + rules.shield_regen_rate * dt, shield_max[u])
                since_damage[b, u] += dt
                if healer[u]:
                    energy[b, u] = min(energy[b, u] + energy_regen[u] * dt, energy_max[u])
            if rules.unit_separation:
                _separate(b, pos, alive, air, radius, next_pos, width, height)
        for u in range(U):
            if not alive[b, u] and target[b, u] >= 0:
                target[b, u] = -1
        st.steps[b] += 1
        # --- reward (SMAC reward_only_positive) and termination
        enemy_total_after = 0.0
        alive_after_enemies = 0
        n_dead_allies = 0
        for u in range(n_agents, U):
            enemy_total_after += hp[b, u] + shield[b, u]
            if alive[b, u]:
                alive_after_enemies += 1
        for u in range(n_agents):
            if not alive[b, u]:
                n_dead_allies += 1
        out.dead_allies[b] = n_dead_allies
        out.dead_enemies[b] = (U - n_agents) - alive_after_enemies
        r = (enemy_total_before - enemy_total_after) + rules.death_value * (alive_before_enemies - alive_after_enemies)
        r = abs(r)
        allies_out = _defeated(alive, healer, b, 0, n_agents)
        enemies_out = _defeated(alive, healer, b, n_agents, U)
        if enemies_out and not allies_out:
            out.won[b] = True
            r += rules.win_value
        if allies_out or enemies_out:
            out.terminated[b] = True
        elif st.steps[b] >= rules.limit:
            out.truncated[b] = True
        out.reward[b] = r * rules.reward_scale


@njit(cache=True, nogil=True)
def observe_kernel(
    rows,
    n_agents,
    slot_unit,
    slot_entity,
    entity_unit,
    units,
    st,
    width,
    height,
    limit,
    sight,
    shoot_range,
    move_amount,
    obs_move,
    obs_own,
    obs_entities,
    obs_entity_mask,
    avail_actions,
    prev_action,
    state_env,
    state_ally,
    state_enemy,
    ally_alive,
    enemy_alive,
):
    """Fill observations, available actions and state for copies with rows[b] True.

    units and st: the bundles of kernel_args.py. Output arrays must be zero where rows[b] is True
    on entry (the wrapper allocates zeros).
    Layout: see layout.py. entity_unit [N, E] maps agent i's entity e to a unit index.
    """
    pos, hp, shield, energy, cooldown, alive = st.pos, st.hp, st.shield, st.energy, st.cooldown, st.alive
    steps, last_action = st.steps, st.last_action
    type_id, hp_max, shield_max, air, hits_air = (
        units.type_id,
        units.hp_max,
        units.shield_max,
        units.air,
        units.hits_air,
    )
    bio, healer, weapon_cooldown, energy_max = units.bio, units.healer, units.weapon_cooldown, units.energy_max
    B, U = hp.shape
    N = n_agents
    E = entity_unit.shape[1]
    S = slot_unit.shape[1]
    n_types = obs_own.shape[2] - 2
    cx = width / 2.0
    cy = height / 2.0
    half_move = move_amount / 2.0  # SMAC checks pathing half a move away
    for b in range(B):
        if not rows[b]:
            continue
        state_env[b, 0] = steps[b] / limit
        for u in range(U):
            st = state_ally[b, u] if u < N else state_enemy[b, u - N]
            if u < N:
                ally_alive[b, u] = alive[b, u]
            else:
                enemy_alive[b, u - N] = alive[b, u]
            if not alive[b, u]:
                continue
            st[0] = hp[b, u] / hp_max[u]
            if u < N:
                if healer[u]:
                    st[1] = energy[b, u] / energy_max[u]
                elif weapon_cooldown[u] > 0:
                    st[1] = max(cooldown[b, u], 0.0) / weapon_cooldown[u]
            st[2] = (pos[b, u, 0] - cx) / cx
            st[3] = (pos[b, u, 1] - cy) / cy
            st[4] = shield[b, u] / shield_max[u] if shield_max[u] > 0 else 0.0
            st[5 + type_id[u]] = 1.0
        for i in range(N):
            if not alive[b, i]:
                avail_actions[b, i, 0] = True
                continue
            la = last_action[b, i]
            if la >= 0:
                prev_action[b, i, min(la, 6)] = 1.0
            x = pos[b, i, 0]
            y = pos[b, i, 1]
            obs_move[b, i, 0] = 1.0 if y + half_move <= height else 0.0
            obs_move[b, i, 1] = 1.0 if y - half_move >= 0.0 else 0.0
            obs_move[b, i, 2] = 1.0 if x + half_move <= width else 0.0
            obs_move[b, i, 3] = 1.0 if x - half_move >= 0.0 else 0.0
            avail_actions[b, i, 1] = True
            for k in range(4):
                avail_actions[b, i, 2 + k] = obs_move[b, i, k] > 0.0
            obs_own[b, i, 0] = hp[b, i] / hp_max[i]
            obs_own[b, i, 1] = shield[b, i] / shield_max[i] if shield_max[i] > 0 else 0.0
            obs_own[b, i, 2 + type_id[i]] = 1.0
            last_target = slot_unit[i, la - 6] if la >= 6 else -1
            # targeted actions
            for j in range(S):
                v = slot_unit[i, j]
                if v < 0 or not alive[b, v]:
                    continue
                if healer[i]:
                    ok = bio[v] and v != i
                else:
                    ok = hits_air[i] or not air[v]
                if ok and _dist(pos, b, i, v) <= shoot_range:
                    avail_actions[b, i, 6 + j] = True
            # entities
            for e in range(E):
                v = entity_unit[i, e]
                if not alive[b, v]:
                    continue
                dx = pos[b, v, 0] - x
                dy = pos[b, v, 1] - y
                d = math.sqrt(dx * dx + dy * dy)
                if d >= sight:
                    continue
                f = obs_entities[b, i, e]
                obs_entity_mask[b, i, e] = True
                f[0] = 1.0
                f[1] = 1.0 if v >= N else 0.0
                f[3] = d / sight
                f[4] = dx / sight
                f[5] = dy / sight
                f[6] = hp[b, v] / hp_max[v]
                f[7] = shield[b, v] / shield_max[v] if shield_max[v] > 0 else 0.0
                f[8 + type_id[v]] = 1.0
                f[8 + n_types] = 1.0 if v == last_target else 0.0
            for j in range(S):
                if avail_actions[b, i, 6 + j]:
                    obs_entities[b, i, slot_entity[i, j], 2] = 1.0
