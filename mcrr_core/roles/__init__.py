"""Roles that explain themselves: profiles of the role clusters of a replay, automatic names,
roles matched across recordings. numpy / scipy only (no torch, no visualisation library).

    from mcrr_core.roles import profile_recording, match_recordings, role_table_markdown
    rr = profile_recording(load_trace(path), window="late")
    print(role_table_markdown(rr))

docs/roles.md describes every number and the naming rules.
"""

from .features import ACTION_KINDS, HEALER_TYPES, step_features
from .matching import PROFILE_FEATURES, MatchPair, RoleMatch, match_recordings
from .naming import NAME_RULES, role_name
from .profile import (
    WINDOWS,
    RecordingRoles,
    RoleProfile,
    parse_window,
    profile_recording,
    profile_windows,
    recording_id,
    sliding_profiles,
    sliding_windows,
    transfer_weights,
    transition_matrix,
    window_bounds,
)
from .table import match_markdown, role_table_markdown

__all__ = [
    "ACTION_KINDS",
    "HEALER_TYPES",
    "step_features",
    "PROFILE_FEATURES",
    "MatchPair",
    "RoleMatch",
    "match_recordings",
    "NAME_RULES",
    "role_name",
    "WINDOWS",
    "RecordingRoles",
    "RoleProfile",
    "parse_window",
    "profile_recording",
    "profile_windows",
    "recording_id",
    "sliding_profiles",
    "sliding_windows",
    "transfer_weights",
    "transition_matrix",
    "window_bounds",
    "match_markdown",
    "role_table_markdown",
]
