"""The layout every episode recording opens with (sent first; it belongs to the application id,
so every episode of a replay shares it).

    Map (bounds fitted to the episode) | Role view + caption | attention bars (a tab per agent)
    Values chart                       | Q per agent         | episode info, role profiles,
    Per-step chart                     |                     | mixer, heads, tokens (tabs)

The time cursor: a blueprint holds no cursor position in this rerun-sdk (its time panel has a
timeline, speed, fps, loop mode and a selection only), so a recording opened from a file starts
where the viewer puts it; the live sinks move a viewer they stream to onto step 0 (see
rerun_stream.py), and a web viewer URL can carry `#when=step@0`.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from mcrr_core.replay.trace import Trace

from .map_view import map_bounds
from .paths import (
    INFO,
    MAP,
    MIXER_ATTENTION,
    MIXER_TOKENS,
    PER_STEP,
    ROLE_CAPTION,
    ROLE_NAMES,
    ROLE_POINTS,
    ROLE_PROFILES,
    ROLE_TRAIL,
    TIMELINE,
    VALUES,
    Q,
    agent_attention_root,
    agent_heads_path,
    agent_map_attention_path,
)
from .role_view import TRAIL_STEPS, RoleProjection

ATTENTION_LINES_SHOWN = (0,)  # agents whose attention lines are visible on the map at first


def _bounds(b) -> rrb.VisualBounds2D:
    x0, x1, y0, y1 = b
    return rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])


def map_view(trace: Trace) -> rrb.Spatial2DView:
    hidden = {
        f"/{agent_map_attention_path(i)}": rrb.EntityBehavior(visible=False)
        for i in range(trace.n_agents)
        if i not in ATTENTION_LINES_SHOWN
    }
    shown = ", ".join(f"a{i}" for i in ATTENTION_LINES_SHOWN if i < trace.n_agents)
    return rrb.Spatial2DView(
        name=f"Map (colour = role; lines = {shown}'s attention)",
        origin=f"/{MAP}",
        visual_bounds=_bounds(map_bounds(trace)),
        overrides=hidden,
    )


def role_view(proj: RoleProjection) -> rrb.Spatial2DView:
    trail = rrb.VisibleTimeRanges(
        timeline=TIMELINE,
        start=rr.TimeRangeBoundary.cursor_relative(seq=-TRAIL_STEPS),
        end=rr.TimeRangeBoundary.cursor_relative(),
    )
    return rrb.Spatial2DView(
        name="Roles: PCA of " + ("z" if proj.source == "role" else "e"),
        origin="/roles",
        contents=[f"/{ROLE_TRAIL}", f"/{ROLE_POINTS}", f"/{ROLE_NAMES}"],
        visual_bounds=_bounds(proj.bounds),
        overrides={f"/{ROLE_TRAIL}": trail},
    )


def attention_view(trace: Trace, i: int) -> rrb.Spatial2DView:
    """Agent i's bars: x = weight (0 to the agent's episode maximum), y = entity (first on top)."""
    E = trace.entity_attention.shape[-1]
    T = trace.n_steps
    top = float(trace.entity_attention[:, i].mean(axis=1).max()) if T else 1.0
    top = max(top, 0.05)
    return rrb.Spatial2DView(
        name=f"a{i} attention",
        origin=f"/{agent_attention_root(i)}",
        contents=["$origin/entities", "$origin/status"],
        visual_bounds=rrb.VisualBounds2D(x_range=[-0.02 * top, 1.25 * top], y_range=[-E + 0.4, 0.6]),
    )


def make_blueprint(trace: Trace, proj: RoleProjection) -> rrb.Blueprint:
    N = trace.n_agents
    attention_tabs = [attention_view(trace, i) for i in range(N)]
    detail_tabs = [
        rrb.TextDocumentView(name="episode", origin=f"/{INFO}"),
        rrb.TextDocumentView(name="role profiles", origin=f"/{ROLE_PROFILES}"),
        rrb.TensorView(
            name="mixer attention (agent x token)",
            origin=f"/{MIXER_ATTENTION}",
            scalar_mapping=rrb.TensorScalarMapping(colormap="Viridis"),
        ),
        rrb.TextDocumentView(name="mixer tokens", origin=f"/{MIXER_TOKENS}"),
    ]
    detail_tabs += [
        rrb.TensorView(
            name=f"a{i} heads x entities",
            origin=f"/{agent_heads_path(i)}",
            scalar_mapping=rrb.TensorScalarMapping(colormap="Viridis"),
        )
        for i in range(N)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                map_view(trace),
                rrb.TimeSeriesView(
                    name="Values: Q_tot, return to go, return",
                    origin=f"/{VALUES}",
                    plot_legend=rrb.PlotLegend(corner="LeftTop"),
                ),
                rrb.TimeSeriesView(
                    name="Per step: reward, cluster silhouette",
                    origin=f"/{PER_STEP}",
                    plot_legend=rrb.PlotLegend(corner="LeftTop"),
                ),
                row_shares=[5, 2, 2],
            ),
            rrb.Vertical(
                role_view(proj),
                rrb.TextDocumentView(name="Role view: what is drawn", origin=f"/{ROLE_CAPTION}"),
                rrb.TimeSeriesView(
                    name="Q of the chosen action, per agent",
                    origin=f"/{Q}",
                    plot_legend=rrb.PlotLegend(corner="RightTop"),
                ),
                row_shares=[4, 1, 4],
            ),
            rrb.Vertical(rrb.Tabs(*attention_tabs), rrb.Tabs(*detail_tabs), row_shares=[3, 2]),
            column_shares=[3, 3, 2],
        ),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        collapse_panels=False,
    )


def log_blueprint(trace: Trace, proj: RoleProjection, rec: rr.RecordingStream, make_active: bool = True) -> None:
    rec.send_blueprint(make_blueprint(trace, proj), make_active=make_active, make_default=True)
