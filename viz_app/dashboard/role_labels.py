"""One name per role cluster of a recording, the same in every view of the dashboard.

The names are the role profiles' (mcrr_core.roles.profile_recording over the whole episode, on
the recorded clusters: what the Roles tab shows for its default window), computed once when
`data.load_view` builds a recording's view and kept with it (so per file version). Legends,
hovers, the map legend, the timeline and the CSV export read them from the view:

    role_label(names, 2)   -> "2 back-line healer"   (a legend entry: the cluster id and its name)
    role_text(names, 2)    -> "role 2 · back-line healer"   (a hover line)

A trace the role profiles cannot read (e.g. a replay that has not recorded a step yet) gets
"role c" names, and every cluster the profiles do not cover is "role c" too.
"""

from __future__ import annotations

from mcrr_core.roles import profile_recording


def recording_role_names(trace, n_clusters: int) -> list[str]:
    """[n_clusters] profile names of a trace's recorded clusters (whole episode)."""
    names = [f"role {c}" for c in range(n_clusters)]
    if int(trace.header.get("n_steps") or 0) <= 0:
        return names
    try:
        rr = profile_recording(trace, window="all", k=n_clusters)
    except (ValueError, KeyError, IndexError):
        return names
    for p in rr.clusters:
        if 0 <= p.cluster < n_clusters:
            names[p.cluster] = str(p.name)
    return names


def role_name(names: list, c: int) -> str:
    """The profile name of cluster c ("dead" for -1)."""
    if c < 0:
        return "dead"
    return str(names[c]) if 0 <= c < len(names) else f"role {c}"


def role_label(names: list, c: int) -> str:
    """Legend entry of cluster c: its id and its name ("dead" for -1)."""
    if c < 0:
        return "dead"
    name = role_name(names, c)
    return name if name == f"role {c}" else f"{c} {name}"


def role_text(names: list, c: int) -> str:
    """Hover line of cluster c: "role 2 · back-line healer" ("role —" for -1)."""
    if c < 0:
        return "role —"
    name = role_name(names, c)
    return name if name == f"role {c}" else f"role {c} · {name}"
