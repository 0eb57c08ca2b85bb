"""Automatic role names from a profile: a position word and an activity word.

The rules read only a profile's numbers, with the same thresholds on every map (no table per
map). They are data (NAME_RULES) so the documentation (docs/roles.md) and the code are one list.

    position   front_share >= 0.6 -> "front-line";  <= 0.4 -> "back-line";  else "mid-line"
    activity   first rule that holds, in this order:
               heal  >= 0.5                                     -> "healer"
               attack >= 0.5 and focus_fire >= 0.75             -> "focus fire"
               attack >= 0.5                                    -> "spread fire"
               move  >= 0.5 and retreat >= 0.6 and attack >= 0.2 -> "kiting"
               move  >= 0.5 and retreat >= 0.6                  -> "retreating"
               move  >= 0.5 and retreat <= 0.4                  -> "advancing"
               move  >= 0.5                                     -> "manoeuvring"
               stop + no_op >= 0.5                              -> "holding"
               otherwise: "mixed " + the two largest of attack, heal, move, hold, e.g.
                                                                   "mixed heal/move"
    name       "<position> <activity>", e.g. "front-line focus fire", "back-line healer";
               a cluster with no living agent-step in the window is "unused"

(move = the four move directions together; retreat = share of move steps away from the
nearest enemy; a missing number, e.g. focus_fire without attacks, fails its comparison.)

Within one recording the names tell the clusters apart (distinct_names): clusters whose names
say the same thing (equal, or "mixed" activities of the same two families in another order,
e.g. "mixed move/attack" and "mixed attack/move") each get the quantity that differs most
between them (of DISTINGUISH_BY, as a share), e.g. "back-line mixed move/attack · move 62%" and
"back-line mixed attack/move · move 38%"; equal numbers too: the cluster id, "· #2".
"""

from __future__ import annotations

import math

POSITION_RULES = (("front_share", ">=", 0.6, "front-line"), ("front_share", "<=", 0.4, "back-line"))
POSITION_DEFAULT = "mid-line"
# (activity, [(quantity, op, threshold), ...]) : the first whose conditions all hold
NAME_RULES = (
    ("healer", [("heal", ">=", 0.5)]),
    ("focus fire", [("attack", ">=", 0.5), ("focus_fire", ">=", 0.75)]),
    ("spread fire", [("attack", ">=", 0.5)]),
    ("kiting", [("move", ">=", 0.5), ("retreat", ">=", 0.6), ("attack", ">=", 0.2)]),
    ("retreating", [("move", ">=", 0.5), ("retreat", ">=", 0.6)]),
    ("advancing", [("move", ">=", 0.5), ("retreat", "<=", 0.4)]),
    ("manoeuvring", [("move", ">=", 0.5)]),
    ("holding", [("hold", ">=", 0.5)]),
)
ACTIVITY_DEFAULT = "mixed"
MIX_FAMILIES = ("attack", "heal", "move", "hold")
UNUSED = "unused"
# the shares a name may add to tell clusters apart, in order of preference on a tie
DISTINGUISH_BY = ("attack", "heal", "move", "hold", "focus_fire", "retreat", "front_share")


def _holds(value, op: str, threshold: float) -> bool:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return False
    return value >= threshold if op == ">=" else value <= threshold


def name_quantities(actions: dict, focus_fire: float, retreat: float, front_share: float) -> dict:
    """The numbers the rules read, from a profile's fields."""
    move = sum(actions.get(k, 0.0) for k in ("move_north", "move_south", "move_east", "move_west"))
    return {
        "heal": actions.get("heal", 0.0),
        "attack": actions.get("attack", 0.0),
        "move": move,
        "hold": actions.get("stop", 0.0) + actions.get("no_op", 0.0),
        "focus_fire": focus_fire,
        "retreat": retreat,
        "front_share": front_share,
    }


def role_name(share: float, actions: dict, focus_fire: float, retreat: float, front_share: float) -> str:
    if not share > 0:
        return UNUSED
    q = name_quantities(actions, focus_fire, retreat, front_share)
    position = next((word for key, op, th, word in POSITION_RULES if _holds(q[key], op, th)), POSITION_DEFAULT)
    activity = next((word for word, conds in NAME_RULES if all(_holds(q[k], op, th) for k, op, th in conds)), None)
    if activity is None:
        top = sorted(MIX_FAMILIES, key=lambda fam: -q[fam])[:2]  # stable: ties keep MIX_FAMILIES order
        activity = f"{ACTIVITY_DEFAULT} {'/'.join(top)}"
    return f"{position} {activity}"


def _same_meaning(name: str) -> str:
    """The name with a "mixed a/b" activity's families sorted: names that say the same thing."""
    head, sep, mix = name.rpartition(f"{ACTIVITY_DEFAULT} ")
    return f"{head}{sep}{'/'.join(sorted(mix.split('/')))}" if sep else name


def distinct_names(names: list[str], quantities: list[dict]) -> list[str]:
    """names [K] (role_name's) made distinct within a recording: each group of names that say the
    same thing gets the quantity (name_quantities' dict per cluster, DISTINGUISH_BY) with the
    widest spread in the group, as a rounded share; an exact tie left after that gets "· #c"."""
    out = list(names)
    groups: dict[str, list[int]] = {}
    for c, n in enumerate(names):
        if n != UNUSED:
            groups.setdefault(_same_meaning(n), []).append(c)
    for members in groups.values():
        if len(members) < 2:
            continue

        def spread(key, members=members):
            vals = [quantities[c].get(key) for c in members]
            vals = [v for v in vals if v is not None and math.isfinite(v)]
            return (max(vals) - min(vals)) if len(vals) == len(members) else -1.0

        key = max(DISTINGUISH_BY, key=spread)  # max keeps the first of equal spreads
        if spread(key) > 0:
            for c in members:
                out[c] = f"{names[c]} · {key.replace('_', ' ')} {100 * quantities[c][key]:.0f}%"
    seen: dict[str, list[int]] = {}
    for c, n in enumerate(out):
        if n != UNUSED:
            seen.setdefault(n, []).append(c)
    for members in seen.values():
        if len(members) > 1:
            for c in members:
                out[c] = f"{out[c]} · #{c}"
    return out
