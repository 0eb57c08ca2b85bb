"""The dashboard's view state as URL query parameters, so a view survives a reload and can be shared.

    ?rec=ID&rec=ID2&focus=ID&step=12&projection=tsne&colour=cluster&agent=3&heads=mean&tab=episode&window=8

ID is a recording's id as the listing gives it (its path under the recordings root). The page
writes the query as the user acts (assets/page.js, `history.replaceState`, no reload); the
server reads it when it builds the layout, from the layout request's Referer (the page's own
URL), so every control starts at its value from the URL. Values are checked here; a recording
id is checked again against the root (data.resolve_id) before anything is read.
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

TABS = ("episode", "fig3", "compare")
HEADS_NAMED = ("mean", "all")
WINDOW_MAX = 30
DEFAULTS = {
    "rec": [],
    "focus": None,
    "step": None,
    "projection": "pca",
    "colour": "cluster",
    "agent": None,
    "heads": "mean",
    "tab": "episode",
    "window": 8,
    "compare": "task",
}


def _int(v, lo=0, hi=None):
    try:
        x = int(v)
    except (TypeError, ValueError):
        return None
    if x < lo or (hi is not None and x > hi):
        return None
    return x


def parse_query(
    url_or_query: str | None,
    methods=("pca", "tsne", "umap"),
    colours=("cluster", "type", "agent", "alive"),
    tabs=TABS,
    compare_modes=("task", "checkpoint", "recording", "cluster"),
) -> dict:
    """The view state in a URL (or its query string); unknown or malformed values -> defaults."""
    out = {k: (list(v) if isinstance(v, list) else v) for k, v in DEFAULTS.items()}
    if not url_or_query:
        return out
    q = urlsplit(url_or_query).query if "://" in url_or_query or url_or_query.startswith("/") else url_or_query
    q = q.lstrip("?")
    args = parse_qs(q, keep_blank_values=False)

    def one(k):
        v = args.get(k)
        return v[-1] if v else None

    out["rec"] = [r for r in dict.fromkeys(args.get("rec", [])) if r]
    focus = one("focus")
    out["focus"] = focus if focus else (out["rec"][0] if out["rec"] else None)
    out["step"] = _int(one("step"))
    out["agent"] = _int(one("agent"))
    w = _int(one("window"), 0, WINDOW_MAX)
    out["window"] = DEFAULTS["window"] if w is None else w
    for key, allowed in (("projection", methods), ("colour", colours), ("tab", tabs), ("compare", compare_modes)):
        v = one(key)
        if v in allowed:
            out[key] = v
    h = one("heads")
    if h in HEADS_NAMED or (h is not None and h.isdigit()):
        out["heads"] = h
    return out
