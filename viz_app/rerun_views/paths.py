"""Entity paths of an episode recording (chosen once; the views, the blueprint, tests and
docs/replay.md use these names), the application id and the one timeline."""

from __future__ import annotations

APPLICATION_ID = "mcrr-replay"
TIMELINE = "step"

MAP = "map"
BORDER = "map/border"
ALLIES = "map/units/allies"
ENEMIES = "map/units/enemies"
ATTACKS = "map/attacks"
MAP_ATTENTION = "map/attention"

ROLES = "roles"
ROLE_POINTS = "roles/agents"
ROLE_TRAIL = "roles/trail"
ROLE_NAMES = "roles/names"
ROLE_CAPTION = "roles/caption"
ROLE_PROFILES = "roles/profiles"

MIXER_ATTENTION = "attention/mixer"
MIXER_TOKENS = "attention/mixer_tokens"

VALUES = "episode/values"
Q_TOT = "episode/values/q_tot"
RETURN = "episode/values/return"
RETURN_TO_GO = "episode/values/return_to_go"
PER_STEP = "episode/per_step"
REWARD = "episode/per_step/reward"
CLUSTER_QUALITY = "episode/per_step/cluster_quality"
INFO = "episode/info"

Q = "q"


def agent_map_attention_path(i: int) -> str:
    """Agent i's entity attention drawn as lines on the map (one entity per agent: toggled alone)."""
    return f"{MAP_ATTENTION}/agent_{i}"


def agent_attention_root(i: int) -> str:
    return f"attention/agent_{i}"


def agent_attention_path(i: int) -> str:
    """Agent i's attention bars (Boxes2D, one bar per entity)."""
    return f"attention/agent_{i}/entities"


def agent_bar_names_path(i: int) -> str:
    """Static labels of agent i's bars: the entity names."""
    return f"attention/agent_{i}/names"


def agent_status_path(i: int) -> str:
    """A mark in agent i's attention view while the agent is dead."""
    return f"attention/agent_{i}/status"


def agent_heads_path(i: int) -> str:
    return f"attention/agent_{i}/heads"


def agent_q_path(i: int) -> str:
    return f"q/agent_{i}"
