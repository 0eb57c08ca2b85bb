"""The role view: each living agent's role representation projected to 2-D, coloured by its role
cluster, with a trail of the last few steps and a caption saying what was clustered and what is
projected.

Position: one PCA (viz_app.projection, the dashboard's "pca" too) of z (the role encoder's
output; e when the checkpoint has no role encoder), fitted once over the living agents of the
whole episode, so positions are comparable from step to step and the view's bounds are fixed
from the episode's extent. Colour: the trace's per-step k-means label (on `cluster_on`, e in
traces without that header field), the same palette as the dashboard.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import rerun as rr

from mcrr_core.replay.trace import Trace

from .. import palette
from ..projection import pca_2d
from .columns import markdown, steps
from .map_view import padded_bounds, short_name
from .paths import ROLE_CAPTION, ROLE_NAMES, ROLE_POINTS, ROLE_TRAIL
from .role_names import EpisodeRoles, role_tag

TRAIL_STEPS = 6  # the trail shows the points of the last TRAIL_STEPS steps before the cursor
MARGIN_FRACTION = 0.08  # of the projection's larger span, around its extent
POINT_FRACTION = 0.022  # point radius, of the larger span
TRAIL_ALPHA = 140
SYMBOLS = {"role": "z", "embedding": "e"}


@dataclass
class RoleProjection:
    points: np.ndarray  # [T, N, 2], y up
    alive: np.ndarray  # [T, N] bool
    ratio: np.ndarray  # [2] explained variance ratio
    source: str  # "role" (z) or "embedding" (e)
    bounds: tuple[float, float, float, float]
    radius: float


def role_source(trace: Trace) -> str:
    return "role" if trace.role.shape[-1] > 0 else "embedding"


def cluster_source(trace: Trace) -> str:
    """What the per-step k-means ran on: the header's `cluster_on` ("embedding" in older traces)."""
    return str(trace.header.get("cluster_on") or "embedding")


def project_roles(trace: Trace) -> RoleProjection:
    T, N = trace.n_steps, trace.n_agents
    source = role_source(trace)
    x = trace.role if source == "role" else trace.embedding
    alive = trace.unit_alive[:T, :N].astype(bool)
    pts, ratio = pca_2d(x, alive)
    pts[..., 1] = -pts[..., 1]  # y up, like the map
    x0, x1, y0, y1 = padded_bounds(pts[alive], 0.0)
    span = max(x1 - x0, y1 - y0, 1e-3)
    bounds = padded_bounds(pts[alive], MARGIN_FRACTION * span, min_span=1e-3)
    return RoleProjection(pts, alive, ratio, source, bounds, POINT_FRACTION * span)


def cluster_name_points(trace: Trace, proj: RoleProjection, roles: EpisodeRoles):
    """(positions [K, 2], cluster ids [K], labels [K], lengths [T]): at each step one point per
    cluster with living members, at their mean position, labelled `r1 back-line focus fire`
    (the role's name from its profile; `r1` without one)."""
    T = trace.n_steps
    clusters = np.where(proj.alive, trace.cluster_step, -1)
    positions, ids, lengths = [], [], []
    for t in range(T):
        present = sorted(int(c) for c in np.unique(clusters[t]) if c >= 0)
        for c in present:
            positions.append(proj.points[t][clusters[t] == c].mean(axis=0))
            ids.append(c)
        lengths.append(len(present))
    labels = [role_tag(c, roles) for c in ids]
    return (
        np.array(positions, np.float32).reshape(-1, 2),
        np.array(ids, np.int64),
        labels,
        np.array(lengths, np.int64),
    )


def role_caption_markdown(trace: Trace, proj: RoleProjection) -> str:
    k = trace.header.get("n_clusters")
    on = cluster_source(trace)
    sym_on, sym_pos = SYMBOLS.get(on, on), SYMBOLS[proj.source]
    return (
        f"**colour**: k-means k={k} on {sym_on} (`{on}`), per step, labels matched step to step; "
        f"**position**: PCA of {sym_pos} (`{proj.source}`), one fit over the living agents of the "
        f"episode (explained variance {proj.ratio[0]:.2f} + {proj.ratio[1]:.2f}); "
        f"**trail**: the last {TRAIL_STEPS} steps; **names**: each cluster's role profile at its members' mean."
    )


def log_role_view(trace: Trace, rec: rr.RecordingStream, roles: EpisodeRoles | None = None) -> RoleProjection:
    """roles/agents (points labelled `a3 r1`, shown on hover, T rows), roles/trail (the same points unlabelled and
    faint; the blueprint shows them over a time range ending at the cursor), roles/names (each
    cluster's role name at its members' mean) and roles/caption."""
    roles = roles or EpisodeRoles()
    T, N = trace.n_steps, trace.n_agents
    proj = project_roles(trace)
    alive, clusters = proj.alive, trace.cluster_step
    colors = palette.cluster_rgba(clusters)[alive]
    agent = np.broadcast_to(np.arange(N), (T, N))[alive]
    labels = [
        f"{short_name(trace, int(i))} r{c}" if c >= 0 else short_name(trace, int(i))
        for i, c in zip(agent, clusters[alive])
    ]
    lengths = alive.sum(axis=1)
    n = int(lengths.sum())
    cols = rr.Points2D.columns(
        positions=proj.points[alive], colors=colors, labels=labels, radii=np.full(n, proj.radius, np.float32)
    ).partition(lengths)
    rec.send_columns(ROLE_POINTS, indexes=steps(T), columns=cols)
    # agents' labels on hover only: the cluster names (roles/names) are what the view shows
    rec.log(ROLE_POINTS, rr.Points2D.from_fields(show_labels=False), static=True)
    faint = colors.copy()
    faint[:, 3] = TRAIL_ALPHA
    cols = rr.Points2D.columns(
        positions=proj.points[alive], colors=faint, radii=np.full(n, 0.45 * proj.radius, np.float32)
    ).partition(lengths)
    rec.send_columns(ROLE_TRAIL, indexes=steps(T), columns=cols)
    pos, ids, names, n = cluster_name_points(trace, proj, roles)
    cols = rr.Points2D.columns(
        positions=pos, colors=palette.cluster_rgba(ids), labels=names, radii=np.zeros(len(ids), np.float32)
    ).partition(n)
    rec.send_columns(ROLE_NAMES, indexes=steps(T), columns=cols)
    rec.log(ROLE_CAPTION, markdown(role_caption_markdown(trace, proj)), static=True)
    return proj
