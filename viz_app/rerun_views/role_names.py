"""Role names per cluster for the labels and the role-profile table, from the role-profile work
(`mcrr_core.roles.profile_recording`): cluster c of an episode gets the name of its profile.

When `mcrr_core.roles` is not installed, or profiling an episode fails, a cluster is named by
its number only (`r1`), and the recording has no role-profile table."""

from __future__ import annotations

from dataclasses import dataclass, field

from mcrr_core.replay.trace import Trace


@dataclass
class EpisodeRoles:
    names: dict[int, str] = field(default_factory=dict)  # cluster id -> role name
    table_markdown: str | None = None  # the role-profile table, if profiled
    error: str | None = None  # why there is no profile


def episode_roles(trace: Trace) -> EpisodeRoles:
    try:
        from mcrr_core.roles import profile_recording, role_table_markdown
    except ImportError:
        return EpisodeRoles(error="role profiles need mcrr_core.roles, which is not installed")
    try:
        roles = profile_recording(trace)
    except (ValueError, KeyError) as e:
        return EpisodeRoles(error=f"role profiles: {e}")
    names = {int(p.cluster): str(p.name) for p in roles.clusters if getattr(p, "name", None)}
    return EpisodeRoles(names=names, table_markdown=role_table_markdown(roles))


def role_tag(cluster: int, roles: EpisodeRoles) -> str:
    """`r1`, or `r1 <name>` when the role profile named it; "" for no cluster (-1)."""
    if cluster < 0:
        return ""
    name = roles.names.get(int(cluster))
    return f"r{cluster} {name}" if name else f"r{cluster}"
