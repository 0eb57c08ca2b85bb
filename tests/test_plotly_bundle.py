"""The plotly.js bundle the dashboard serves: the fetched cartesian partial bundle only when it is
of Dash's own plotly.js version, Dash's full bundle otherwise or when asked for ("dash")."""

from __future__ import annotations

import pytest

from viz_app import plotly_bundle as PB
from viz_app.dashboard.app import plotly_bundle_path

HEADER = "/**\n* plotly.js {kind}v{version}\n* Copyright 2012-2026, Plotly, Inc.\n*/\n(function(){{}})"


def test_versions_are_read_from_both_headers(tmp_path):
    full, part = tmp_path / "full.js", tmp_path / "part.js"
    full.write_text(HEADER.format(kind="", version="4.1.1"))
    part.write_text(HEADER.format(kind="(cartesian - minified) ", version="4.1.1"))
    assert PB.bundle_version(full) == PB.bundle_version(part) == "4.1.1"
    assert PB.bundle_version(tmp_path / "missing.js") is None
    assert PB.dash_plotly_version() is not None  # the plotly package's own bundle names its version


def test_the_fetched_bundle_is_served_only_at_dashs_version(tmp_path, monkeypatch):
    monkeypatch.delenv("MCRR_PLOTLY_JS", raising=False)
    fetched = tmp_path / PB.FILE
    monkeypatch.setattr(PB, "default_path", lambda: fetched)
    assert plotly_bundle_path() is None  # nothing fetched: Dash's bundle
    fetched.write_text(HEADER.format(kind="(cartesian - minified) ", version="0.0.1"))
    assert plotly_bundle_path() is None  # another plotly.js than Dash's: not served
    fetched.write_text(HEADER.format(kind="(cartesian - minified) ", version=PB.dash_plotly_version()))
    assert plotly_bundle_path() == fetched
    assert plotly_bundle_path("dash") is None  # asked for Dash's full bundle
    monkeypatch.setenv("MCRR_PLOTLY_JS", "dash")
    assert plotly_bundle_path() is None
    with pytest.raises(SystemExit, match="not found"):
        plotly_bundle_path(str(tmp_path / "nope.js"))
