"""The soak benchmark in its 1-minute mode: 4 Chromium tabs against one server while a replay
grows a trace. Checks the run is clean (no HTTP error, no page or server error, every tab
answers a step change at the end) and that its measurements exist; timings are the
benchmark's business (`mcrr bench dashboard --soak`), not this test's."""

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/usr/bin/chromium").exists(), reason="Debian's chromium is not installed")
pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")


def test_one_minute_soak_is_clean():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from viz_app.dashboard_soak import run_soak

    lines = []
    [row] = run_soak(minutes=1.0, tabs=4, seed=0, log=lines.append)
    assert row["errors"] == 0 and row["http_5xx"] == 0 and row["server_tracebacks"] == 0, "\n".join(lines)
    assert row["tabs_answering"] == 4 and row["actions"] > 0 and row["callbacks"] > row["actions"] / 4
    assert 0 < row["p50_ms"] <= row["p95_ms"] <= row["max_ms"]
    assert row["peak_rss_mb"] > 10 and row["rss_end_mb"] is not None
