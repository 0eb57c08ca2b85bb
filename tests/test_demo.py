"""`mcrr demo` replays a checkpoint on a source and an unseen task of its series, writes traces
and .rrd files, and serves the dashboard on 127.0.0.1 (a short-lived process). It runs on an
untrained checkpoint of the demo's tasks; that the default shipped checkpoint is there and
replays is tests/test_shipped_checkpoints.py's."""

import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_writes_recordings_and_serves_the_dashboard(tmp_path, untrained_m_with_unseen):
    port = free_port()
    env = dict(os.environ, MCRR_THREADS="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mcrr_core.cli",
            "demo",
            "--checkpoint",
            str(untrained_m_with_unseen),
            "--recordings",
            str(tmp_path),
            "--port",
            str(port),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.time() + 120
        body = None
        while time.time() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                    body = r.read().decode()
                    break
            except OSError:
                time.sleep(0.5)
        assert body is not None, (
            f"dashboard never answered; demo output:\n{proc.stdout.read() if proc.poll() is not None else ''}"
        )
        assert "_dash-config" in body or "dash" in body.lower()
        traces = list(tmp_path.rglob("*.trace.safetensors"))
        rrds = list(tmp_path.rglob("*.rrd"))
        assert len(traces) >= 2 and len(rrds) >= 2  # a source and an unseen task
    finally:
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert f"http://127.0.0.1:{port}/" in out and "rerun " in out
