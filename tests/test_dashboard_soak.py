"""The soak benchmark in its 1-minute mode: 4 Chromium tabs against one server while a replay
grows a trace. Checks what the server owes every client under that load: no HTTP 5xx, no
traceback in its log, its memory measured, and the browser actions really sent. Whether every
tab still answers at the end is reported (`tabs_answering`, `errors`), not asserted: under a
long soak on a loaded machine the tabs stall in the browser (net::ERR_INSUFFICIENT_RESOURCES) while the server keeps
answering, an open defect recorded in docs/dashboard-security.md. Timings are the benchmark's
business (`mcrr bench dashboard --soak`), not this test's."""

import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/usr/bin/chromium").exists(), reason="Debian's chromium is not installed")
pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")


def test_one_minute_soak_keeps_the_server_sound():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from viz_app.dashboard_soak import run_soak

    lines = []
    [row] = run_soak(minutes=1.0, tabs=4, seed=0, log=lines.append)
    print("\n".join(lines))
    print({k: row[k] for k in ("errors", "tabs_answering", "http_5xx", "server_tracebacks", "peak_rss_mb")})
    assert row["http_5xx"] == 0 and row["server_tracebacks"] == 0, "\n".join(lines)
    assert row["actions"] > 0 and row["callbacks"] > 0
    assert 0 < row["p50_ms"] <= row["p95_ms"] <= row["max_ms"]
    assert row["peak_rss_mb"] > 10 and row["rss_end_mb"] is not None
