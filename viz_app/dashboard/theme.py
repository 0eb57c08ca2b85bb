"""Colours, palettes and the base Plotly layout of the dashboard (dark theme; CSS in assets/)."""

from __future__ import annotations

from .. import palette

BG = "#0d1117"
PANEL = "#151b23"
GRID = "#232b36"
TEXT = "#e6edf3"
MUTED = "#8b949e"
ACCENT = "#f0b429"  # the selected agent, the step marker, attention lines
DEAD = palette.DEAD
ENEMY = palette.ENEMY_FILL
ENEMY_EDGE = palette.ENEMY
HEAL = palette.HEAL
HP_OK = "#3fb950"
HP_BG = "#30363d"
FONT = "Inter, 'Segoe UI', 'Helvetica Neue', Arial, sans-serif"

# role clusters and agents: the palette shared with the Rerun recordings (viz_app/palette.py)
CLUSTER = list(palette.CLUSTER)
AGENTS = list(palette.AGENTS)
UNIT_TYPE_COLOUR = {
    "marine": "#4cc9f0",
    "marauder": "#ffd166",
    "medivac": "#06d6a0",
    "stalker": "#b388ff",
    "zealot": "#ff9f1c",
}
UNIT_TYPE_SIZE = {"marine": 11, "marauder": 16, "medivac": 17, "stalker": 15, "zealot": 13}
UNIT_TYPE_SYMBOL = {
    "marine": "circle",
    "marauder": "square",
    "medivac": "diamond",
    "stalker": "hexagon",
    "zealot": "triangle-up",
}
TASKS = ["#4cc9f0", "#ff9f1c", "#06d6a0", "#f72585", "#b388ff", "#ffd166"]
RECORDING_SYMBOLS = ["circle", "diamond", "square", "triangle-up", "cross", "star", "hexagon", "x"]

# magma-like sequential scale for attention weights
ATTENTION_SCALE = [
    [0.0, "#0d1117"],
    [0.08, "#1d1147"],
    [0.25, "#51127c"],
    [0.45, "#b73779"],
    [0.7, "#fc8961"],
    [1.0, "#fcfdbf"],
]

GRAPH_CONFIG = {
    "displaylogo": False,
    "scrollZoom": True,
    "modeBarButtonsToRemove": ["lasso2d", "select2d", "autoScale2d", "toggleSpikelines"],
    "toImageButtonOptions": {"format": "png", "scale": 2},
}


def axis(**kw) -> dict:
    a = {
        "gridcolor": GRID,
        "zerolinecolor": GRID,
        "linecolor": GRID,
        "tickfont": {"color": MUTED, "size": 11},
        "title": {"font": {"color": MUTED, "size": 12}},
    }
    a.update(kw)
    return a


def layout(title: str = "", height: int | None = None, **kw) -> dict:
    out = {
        "title": {
            "text": title,
            "x": 0.01,
            "xanchor": "left",
            "y": 0.98,
            "yanchor": "top",
            "font": {"size": 14, "color": TEXT},
        },
        "paper_bgcolor": PANEL,
        "plot_bgcolor": PANEL,
        "font": {"family": FONT, "color": TEXT, "size": 12},
        "margin": {"l": 48, "r": 16, "t": 40, "b": 36},
        "hoverlabel": {"bgcolor": "#1f2630", "bordercolor": GRID, "font": {"color": TEXT, "family": FONT}},
        "legend": {"bgcolor": "rgba(0,0,0,0)", "font": {"color": MUTED, "size": 11}},
        "xaxis": axis(),
        "yaxis": axis(),
    }
    if height:
        out["height"] = height
    out.update(kw)
    return out


def message_figure(text: str, title: str = "", height: int | None = None, error: bool = False) -> dict:
    """An empty panel that says why it is empty."""
    return {
        "data": [],
        "layout": layout(
            title,
            height=height,
            xaxis=axis(visible=False),
            yaxis=axis(visible=False),
            annotations=[
                {
                    "text": text,
                    "showarrow": False,
                    "xref": "paper",
                    "yref": "paper",
                    "x": 0.5,
                    "y": 0.5,
                    "font": {"color": ENEMY_EDGE if error else MUTED, "size": 13},
                }
            ],
        ),
    }
