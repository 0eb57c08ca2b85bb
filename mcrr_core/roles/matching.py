"""Roles matched across recordings: the same role gets the same global id (and colour) everywhere.

    m = match_recordings([trace_a, trace_b])          # or RecordingRoles
    m.maps[1]            # {cluster of recording 1: global role id}
    m.pairs              # matched clusters with their distance and profile differences

Every recording is matched to the reference (the first) with the Hungarian algorithm (scipy's
linear_sum_assignment) on a cost matrix of cluster-to-cluster distances; the reference's
cluster c is global role c, and a cluster left without a partner (more clusters than the
reference has in use) takes the next free id.

Which distance depends on whether the recordings share coordinates:
  * "centroid": recordings of one checkpoint clustered on the same vector (z or e): the
    Euclidean distance between cluster centroids in that role space.
  * "profile": recordings of different checkpoints (or clustered on different vectors): their
    networks' z and e do not share coordinates, so centroids say nothing; the distance is the
    Euclidean distance between *standardised profile vectors* (PROFILE_FEATURES, each z-scored
    over all clusters in use of all the recordings; a missing value counts as the mean).
Only clusters in use (share > 0 in the window) are matched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .features import ACTION_KINDS
from .profile import RecordingRoles, profile_recording

# behaviour only: Q values are on each network's own scale, unit types differ between maps, and the
# four move directions depend on where a map puts the enemy (their sum and `retreat` do not)
PROFILE_FEATURES = (
    "actions.stop",
    "actions.move",
    "actions.attack",
    "actions.heal",
    "focus_fire",
    "retreat",
    "hp",
    "dist_enemy",
    "dist_centroid",
    "front_share",
)
MOVES = tuple(a for a in ACTION_KINDS if a.startswith("move_"))
DIFFERENCE_FIELDS = PROFILE_FEATURES
METHODS = ("auto", "centroid", "profile")


@dataclass
class MatchPair:
    recordings: tuple  # (reference id, other id)
    clusters: tuple  # (reference cluster, other cluster)
    names: tuple  # their role names
    role: int  # the global role id they share
    distance: float
    differences: list  # [(field, reference value, other value)], largest standardised first
    method: str = "centroid"  # the distance used for this pair of recordings

    def as_dict(self) -> dict:
        return {
            "match": self.role,
            "recordings": list(self.recordings),
            "clusters": list(self.clusters),
            "names": list(self.names),
            "distance": _num(self.distance),
            "method": self.method,
            "differences": [{"field": f, "values": [_num(a), _num(b)]} for f, a, b in self.differences],
        }


@dataclass
class RoleMatch:
    recordings: list  # ids, reference first
    method: str  # "centroid" | "profile" | "mixed" (pairs differ: see methods)
    why: str  # one line per recording after the first: which distance and why
    maps: list  # per recording {cluster: global role id}
    methods: list = field(default_factory=list)  # per recording after the first: "centroid" | "profile"
    pairs: list = field(default_factory=list)
    roles: list = field(default_factory=list)  # the RecordingRoles that were matched

    def global_role(self, recording: int, cluster: int) -> int:
        return self.maps[recording].get(int(cluster), -1)

    def relabel(self, recording: int, labels: np.ndarray) -> np.ndarray:
        """labels [...] of one recording -> global role ids (-1 stays -1)."""
        labels = np.asarray(labels, np.int64)
        lut = np.full(max(max(self.maps[recording].keys(), default=-1), int(labels.max(initial=-1))) + 1, -1, np.int64)
        for c, g in self.maps[recording].items():
            lut[c] = g
        return np.where(labels >= 0, lut[np.clip(labels, 0, None)], -1)


def _num(v):
    v = float(v)
    return None if not np.isfinite(v) else round(v, 6)


def profile_value(p, name: str) -> float:
    if name == "actions.move":
        return float(sum(p.actions.get(a, 0.0) for a in MOVES))
    if name.startswith("actions."):
        return float(p.actions.get(name.split(".", 1)[1], 0.0))
    return float(getattr(p, name))


def profile_matrix(roles: list[RecordingRoles], used: list[list[int]]) -> list[np.ndarray]:
    """Standardised profile vectors [n_used, F] per recording (z-scored over all of them)."""
    raw = [
        np.array([[profile_value(r.clusters[c], f) for f in PROFILE_FEATURES] for c in u], np.float64).reshape(
            len(u), len(PROFILE_FEATURES)
        )
        for r, u in zip(roles, used)
    ]
    allv = np.concatenate(raw, 0)  # [clusters in use, F]
    ok = np.isfinite(allv)
    n = np.maximum(ok.sum(0), 1)
    mean = np.where(ok, allv, 0.0).sum(0) / n
    std = np.sqrt((np.where(ok, allv - mean, 0.0) ** 2).sum(0) / n)
    std = np.where(std > 1e-12, std, 1.0)  # a constant feature does not separate
    return [np.where(np.isfinite(x), (x - mean) / std, 0.0) for x in raw]


def choose_method(a: RecordingRoles, b: RecordingRoles) -> tuple[str, str]:
    """The distance for matching b's clusters to a's, and why."""
    same_ck = (a.checkpoint_path or a.checkpoint) == (b.checkpoint_path or b.checkpoint)
    if (
        same_ck
        and a.cluster_on == b.cluster_on
        and a.cluster_on in ("role", "embedding")
        and a.centroids.shape[-1] == b.centroids.shape[-1]
    ):
        sym = "z" if a.cluster_on == "role" else "e"
        return "centroid", f"{b.recording}: one checkpoint, cluster centroids of {sym} share coordinates"
    return "profile", (
        f"{b.recording}: another checkpoint or clustered space than {a.recording}; their role vectors "
        f"do not share coordinates, so clusters are matched on standardised behaviour profiles"
    )


def match_recordings(items, window="all", method: str = "auto") -> RoleMatch:
    """Match the role clusters of several recordings (Traces or RecordingRoles) to the first's.

    method: "auto" (per recording: centroid when it shares the first's checkpoint and clustered
    space, else profile), "centroid" or "profile" for all. Returns a RoleMatch (maps, pairs with
    distance and profile differences)."""
    from scipy.optimize import linear_sum_assignment  # imported here: scipy.optimize takes ~1 s to import

    roles = [x if isinstance(x, RecordingRoles) else profile_recording(x, window=window) for x in items]
    if not roles:
        raise ValueError("match_recordings: no recordings given")
    if method not in METHODS:
        raise ValueError(f"match_recordings: method {method!r} is not one of {', '.join(METHODS)}")
    used = [[c for c, p in enumerate(r.clusters) if p.share > 0] for r in roles]
    std_profiles = profile_matrix(roles, used)
    ref = roles[0]
    maps, pairs, methods, whys = [{c: c for c in used[0]}], [], [], []
    for j in range(1, len(roles)):
        auto, why = choose_method(ref, roles[j])
        how = auto if method == "auto" else method
        if how == "centroid" and auto != "centroid":
            raise ValueError(f"match_recordings: centroid matching needs one checkpoint and clustered space ({why})")
        if how != auto:
            why = f"{roles[j].recording}: standardised behaviour profiles (asked for)"
        methods.append(how)
        whys.append(why)
        if how == "profile":
            a, b = std_profiles[0], std_profiles[j]
        else:
            a, b = ref.centroids[used[0]], roles[j].centroids[used[j]]
        mapping: dict[int, int] = {}
        if len(a) and len(b):
            cost = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))  # [n_ref, n_j]
            rows, cols = linear_sum_assignment(cost)
            for r_, c_ in zip(rows, cols):
                gc, oc = used[0][r_], used[j][c_]
                mapping[oc] = gc
                pa, pb = ref.clusters[gc], roles[j].clusters[oc]
                dz = np.abs(std_profiles[0][r_] - std_profiles[j][c_])
                order = np.argsort(-dz, kind="stable")[:3]
                diffs = [
                    (
                        PROFILE_FEATURES[f],
                        profile_value(pa, PROFILE_FEATURES[f]),
                        profile_value(pb, PROFILE_FEATURES[f]),
                    )
                    for f in order
                ]
                pairs.append(
                    MatchPair(
                        recordings=(ref.recording, roles[j].recording),
                        clusters=(gc, oc),
                        names=(pa.name, pb.name),
                        role=gc,
                        distance=float(cost[r_, c_]),
                        differences=diffs,
                        method=how,
                    )
                )
        nxt = max([ref.k - 1] + [g for m in maps for g in m.values()]) + 1
        for oc in used[j]:
            if oc not in mapping:
                mapping[oc] = nxt
                nxt += 1
        maps.append(dict(sorted(mapping.items())))
    kinds = set(methods)
    overall = kinds.pop() if len(kinds) == 1 else ("mixed" if kinds else "centroid")
    return RoleMatch(
        recordings=[r.recording for r in roles],
        method=overall,
        why="\n".join(whys),
        maps=maps,
        pairs=pairs,
        roles=roles,
        methods=methods,
    )
