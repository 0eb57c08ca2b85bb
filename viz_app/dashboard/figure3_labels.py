"""Where Figure 3 puts its agent numbers (and the map its enemy numbers), and how far Figure 3's
panels reach.

Figure 3 numbers the living agents of each panel's step beside their markers. Agents within
`merge` of each other (a fraction of the panel) share one label ("0,3,5"): seven numbers on
one spot cannot be read apart, one list can. Each label takes the one of eight positions around
its group (plotly textposition) that overlaps least with the labels placed before it, with the
panel's markers and with the panel's edge, its box estimated from the font size at the
publication size (the smallest the figure is drawn at: a panel about PANEL_PX px).

`panel_ranges` pads the shared x / y ranges of the panels so that every dashed role circle
and a label beside any marker lie inside them.

The map numbers its enemies the same way (`place_labels` with its panel's size, the allies as
markers to keep clear of). All geometry here is in panel fractions: (x - x0) / (x1 - x0), the same for y.
"""

from __future__ import annotations

import numpy as np

POSITIONS = (
    "top center",
    "bottom center",
    "middle right",
    "middle left",
    "top right",
    "top left",
    "bottom right",
    "bottom left",
)
# beside, then under a unit: the map draws each unit's health bar just above it
BESIDE_FIRST = ("middle right", "middle left", "bottom center", "bottom right", "bottom left", "top right", "top left")
PANEL_PX = (215.0, 132.0)  # a panel's plot area at the 700 x 260 px publication size
CHAR_W, LINE_H = 0.6, 1.25  # a label character's width and a line's height, in font sizes


def panel_ranges(extent, circles=(), pad: float = 0.08) -> tuple[list[float], list[float]]:
    """([x0, x1], [y0, y1]) covering `extent` (x0, x1, y0, y1) and every circle (cx, cy, r),
    widened by `pad` of the span on each side (room for a label beside an edge marker)."""
    x0, x1, y0, y1 = (float(v) for v in extent)
    for cx, cy, r in circles:
        x0, x1, y0, y1 = min(x0, cx - r), max(x1, cx + r), min(y0, cy - r), max(y1, cy + r)
    dx, dy = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
    return [x0 - pad * dx, x1 + pad * dx], [y0 - pad * dy, y1 + pad * dy]


def group_points(uv: np.ndarray, merge: float) -> list[list[int]]:
    """Indices of points uv [n, 2] (panel fractions) grouped greedily: a point joins the first
    group whose first point lies within `merge` (in x and in y), else starts a group."""
    groups: list[list[int]] = []
    for k in range(len(uv)):
        for g in groups:
            if np.all(np.abs(uv[g[0]] - uv[k]) <= merge):
                g.append(k)
                break
        else:
            groups.append([k])
    return groups


def label_box(u: float, v: float, text: str, position: str, font: float, marker: float, panel_px=PANEL_PX) -> tuple:
    """(u0, u1, v0, v1) of a label at `position` around a marker at (u, v), in panel fractions;
    font and marker sizes in px of a panel `panel_px` (width, height) px large."""
    w = len(text) * CHAR_W * font / panel_px[0]
    h = LINE_H * font / panel_px[1]
    ru, rv = 0.5 * marker / panel_px[0], 0.5 * marker / panel_px[1]
    vert, horiz = position.split()
    cu = {"left": u - ru - w / 2, "right": u + ru + w / 2, "center": u}[horiz]
    cv = {"top": v + rv + h / 2, "bottom": v - rv - h / 2, "middle": v}[vert]
    return cu - w / 2, cu + w / 2, cv - h / 2, cv + h / 2


def _overlap(a, b) -> float:
    du = min(a[1], b[1]) - max(a[0], b[0])
    dv = min(a[3], b[3]) - max(a[2], b[2])
    return du * dv if du > 0 and dv > 0 else 0.0


def _outside(box) -> float:
    """Area of the box outside the panel [0, 1] x [0, 1]."""
    inside = _overlap(box, (0.0, 1.0, 0.0, 1.0))
    return (box[1] - box[0]) * (box[3] - box[2]) - inside


def place_labels(
    uv: np.ndarray,
    names: list[str],
    font: float,
    marker: float,
    merge: float = 0.05,
    panel_px=PANEL_PX,
    others: np.ndarray | None = None,
    positions=POSITIONS,
) -> list[tuple]:
    """Labels for points uv [n, 2] named `names`: [(point indices, text, textposition, box)], one
    per group of points within `merge` of each other, each at its least-overlapping position;
    `others` [m, 2]: markers without a label that the labels should not cover either;
    `positions`: the candidates in order of preference (on equal overlap the first wins)."""
    ru, rv = 0.5 * marker / panel_px[0], 0.5 * marker / panel_px[1]
    markers = [(u - ru, u + ru, v - rv, v + rv) for u, v in uv]
    extra = [(u - ru, u + ru, v - rv, v + rv) for u, v in (others if others is not None else [])]
    placed: list[tuple] = []
    for g in group_points(uv, merge):
        text = ",".join(names[k] for k in g)
        u, v = uv[g].mean(axis=0)
        own = set(g)

        def cost(pos, u=u, v=v, text=text, own=own):
            box = label_box(u, v, text, pos, font, marker, panel_px)
            return (
                sum(_overlap(box, p[3]) for p in placed)
                + sum(_overlap(box, m) for k, m in enumerate(markers) if k not in own)
                + sum(_overlap(box, m) for m in extra)
                + 4 * _outside(box)
            )

        pos = min(positions, key=cost)  # min keeps the first of equal costs: above, then below
        placed.append((g, text, pos, label_box(u, v, text, pos, font, marker, panel_px)))
    return placed
