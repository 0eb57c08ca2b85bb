"""The dashboard server against hostile or careless input: each test is one fault a user could
cause (a crafted trace, odd recording ids, huge bodies, a foreign Host, malformed callback
arguments, a stuck callback, SIGTERM, a bad port, a killed --rrd replay), and checks the
server answers it with a clear refusal and keeps serving the good recordings."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mcrr_core.replay.trace import save_trace
from viz_app.dashboard import app as A
from viz_app.dashboard import data as D
from viz_app.dashboard import server_guard as G
from viz_app.dashboard.projections import ProjectionService
from viz_app.synthetic_traces import make_trace

REPO = Path(__file__).resolve().parents[1]
GOOD = "good/episode_000.trace.safetensors"


@pytest.fixture()
def root(tmp_path):
    D.clear_cache()
    save_trace(make_trace(n_steps=30, seed=0), tmp_path / GOOD)
    return tmp_path


def _body(app, first_output: str, inputs: dict, state: dict | None = None) -> dict:
    """The JSON dash-renderer posts to /_dash-update-component for one callback."""
    key = next(k for k in app.callback_map if k.lstrip(".").startswith(first_output))
    spec = app.callback_map[key]
    outs = [{"id": p.rsplit(".", 1)[0], "property": p.rsplit(".", 1)[1]} for p in key.strip(".").split("...")]
    ins = [
        {"id": i["id"], "property": i["property"], "value": inputs.get(f"{i['id']}.{i['property']}")}
        for i in spec["inputs"]
    ]
    sts = [
        {
            "id": s["id"],
            "property": s["property"],
            "value": {**inputs, **(state or {})}.get(f"{s['id']}.{s['property']}"),
        }
        for s in spec["state"]
    ]
    return {
        "output": key,
        "outputs": outs if len(outs) > 1 else outs[0],
        "inputs": ins,
        "state": sts,
        "changedPropIds": [next(iter(inputs))],
    }


def _step_inputs(focus, step=0, head="mean", agent=0, proj=None):
    """Inputs of the callbacks behind the step views: the episode's per-step tables
    ("episode-data.data"), the inspected agent's ("agent-data.data") and the step range
    ("step.max", whose state holds the step)."""
    return {
        "step.value": step,
        "proj.data": proj,
        "focus.value": focus,
        "colour.value": "cluster",
        "trail.value": 8,
        "agent.value": agent,
        "head.value": head,
        "map-opts.value": ["attention"],
        "version.data": None,
    }


def _write_crafted(trace, path: Path) -> None:
    """Write a trace as a careless or hostile tool would: no validation on the way out."""
    import numpy as np
    from safetensors.numpy import save

    from mcrr_core.replay.trace import HEADER_KEY

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(
        save(
            {k: np.ascontiguousarray(v) for k, v in trace.arrays.items()},
            metadata={HEADER_KEY: json.dumps(trace.header)},
        )
    )


def _post(client, body, **kw):
    return client.post("/_dash-update-component", data=json.dumps(body), content_type="application/json", **kw)


# ------------------------------------------------------------------ a crafted trace header
def test_a_trace_claiming_a_billion_clusters_is_listed_as_unreadable_and_the_page_still_works(root):
    """Header n_clusters = 10^9 (the views would build a 10^9-entry colour list): refused from
    the header alone, named in the listing; the good recording beside it is drawn."""
    bad = make_trace(n_steps=30, seed=1)
    bad.header["n_clusters"] = 1_000_000_000
    _write_crafted(bad, root / "aaa/episode_000.trace.safetensors")  # listed first
    rows, _, errors, summary, _, selected = A.refresh_recordings(root, 0, [], None)
    listing = {r.id: r for r in D.scan_recordings(root)}
    bad_row = listing["aaa/episode_000.trace.safetensors"]
    assert bad_row.error and "n_clusters" in bad_row.error and "1000000000" in bad_row.error
    assert selected == [GOOD] and summary.startswith("1 recording")
    app = A.create_app(root)
    c = app.server.test_client()
    t0 = time.perf_counter()
    r = _post(
        c,
        _body(
            app,
            "timeline-graph.figure",
            {
                "focus.value": "aaa/episode_000.trace.safetensors",
                "agent.value": 0,
                "head.value": "mean",
                "version.data": None,
            },
        ),
    )
    assert r.status_code == 200 and time.perf_counter() - t0 < 10
    fig = r.get_json()["response"]["timeline-graph"]["figure"]
    assert fig["data"] == [] and "n_clusters" in json.dumps(fig["layout"])
    r = _post(
        c,
        _body(
            app,
            "timeline-graph.figure",
            {"focus.value": GOOD, "agent.value": 0, "head.value": "mean", "version.data": None},
        ),
    )
    assert r.status_code == 200 and r.get_json()["response"]["timeline-graph"]["figure"]["data"]


def test_a_callback_that_cannot_finish_is_stopped_and_answered_with_an_error(root, monkeypatch):
    """A view stuck in a loop (as one over a 10^9-entry range would be) is stopped at the
    deadline and answered 503; the server answers the next request at once."""
    monkeypatch.setattr(G, "LIMITS", G.Limits(callback_s=1.0))
    stop = threading.Event()
    real = A.fg.timeline_figure

    def endless(view, *a, **k):
        while not stop.is_set():
            pass
        return real(view, *a, **k)

    app = A.create_app(root)
    c = app.server.test_client()
    # the first request sets the server up (Dash builds the layout's first view then): before the view gets stuck
    assert _post(c, _body(app, "episode-data.data", _step_inputs(GOOD, 0))).status_code == 200
    monkeypatch.setattr(A.fg, "timeline_figure", endless)
    out = {}

    def call():
        out["r"] = _post(
            c,
            _body(
                app,
                "timeline-graph.figure",
                {"focus.value": GOOD, "agent.value": 0, "head.value": "mean", "version.data": None},
            ),
        )

    th = threading.Thread(target=call, daemon=True)
    t0 = time.perf_counter()
    th.start()
    th.join(timeout=15)
    stop.set()  # frees the thread if nothing stopped it
    th.join(timeout=5)
    assert "r" in out and time.perf_counter() - t0 < 15
    assert out["r"].status_code == 503 and "ran past 1 s" in out["r"].get_data(as_text=True)
    r = _post(c, _body(app, "episode-data.data", _step_inputs(GOOD, 3)))
    assert r.status_code == 200 and len(r.get_json()["response"]["episode-data"]["data"]["info"]) == 30


# ------------------------------------------------------------------ recording ids
@pytest.mark.parametrize(
    "rid",
    [
        "./good/episode_000.trace.safetensors",
        "good//episode_000.trace.safetensors",
        "good/./episode_000.trace.safetensors",
        "good/episode_000.trace.safetensors/",
    ],
)
def test_non_canonical_ids_of_a_listed_recording_are_refused(root, rid):
    with pytest.raises(D.UnsafePath, match="not canonical|not a .trace"):
        D.resolve_id(root, rid)
    assert D.resolve_id(root, GOOD) == (root / GOOD).resolve()
    version = A.selection_version(root, [rid], None, None)
    assert version["ids"] == [] and "refused" in version["errors"][0]


def test_thirty_projection_requests_with_id_variants_write_one_cache_file(root):
    """Variants of one id cannot multiply the projection cache: only the listed id projects."""
    service = ProjectionService()
    variants = ["./" * (k % 4) + GOOD.replace("/", "/" + "./" * (k // 4)) for k in range(1, 31)]
    variants += ["good" + "/" * (k + 2) + "episode_000.trace.safetensors" for k in range(30)]
    for v in variants:
        assert service.request(root, [v, GOOD], "pca").state == "error"
    assert list(root.rglob("*.npz")) == []
    for _ in range(30):
        assert service.request(root, [GOOD], "pca").state == "ready"
        ProjectionService().request(root, [GOOD], "pca")  # fresh servers: read from the one file
    assert len(list(root.rglob("*.npz"))) == 1


def test_an_unlisted_id_and_too_many_ids_are_refused(root):
    (root / "good/other.trace.safetensors.proj-pca-0.npz").write_bytes(b"x")
    with pytest.raises(D.UnsafePath, match="refused"):
        D.resolve_id(root, "good/other.trace.safetensors.proj-pca-0.npz")
    many = [f"r{k}/episode_000.trace.safetensors" for k in range(G.LIMITS.ids_per_request + 1)]
    st = ProjectionService().request(root, many, "pca")
    assert st.state == "error" and f"at most {G.LIMITS.ids_per_request}" in st.error
    assert A.toggle_recording(root, GOOD, many[:-1]) is A.no_update  # the selection is full
    version = A.selection_version(root, [GOOD] * (G.LIMITS.ids_per_request + 3), None, None)
    assert len(version["ids"]) == G.LIMITS.ids_per_request and "at most" in version["errors"][0]


def test_projection_cache_is_pruned_oldest_first(root):
    files = []
    for k in range(6):
        p = root / f"good/episode_000.trace.safetensors.proj-pca-{k:016x}.npz"
        p.write_bytes(b"\0" * 1000)
        os.utime(p, (1_000_000 + k, 1_000_000 + k))
        files.append(p)
    removed = G.prune_projection_cache(root, max_bytes=3500)
    assert sorted(removed) == files[:3]
    assert [p.exists() for p in files] == [False] * 3 + [True] * 3
    assert (root / GOOD).exists()  # traces are never touched


# ------------------------------------------------------------------ request size, Host
def test_a_30_mb_body_is_refused_unread_and_a_long_id_is_not_echoed(root):
    app = A.create_app(root)
    c = app.server.test_client()
    body = _body(app, "episode-data.data", _step_inputs(GOOD))
    body["pad"] = "x" * (30 << 20)
    r = _post(c, body)
    assert r.status_code == 413 and len(r.get_data()) < 300
    long_id = "a/" * 200_000 + "episode_000.trace.safetensors"  # 400 kB, under the body limit
    r = _post(c, _body(app, "episode-data.data", _step_inputs(long_id)))
    text = r.get_data(as_text=True)
    assert r.status_code == 400 and "longer than 512" in text and len(text) < 300
    with pytest.raises(D.UnsafePath) as e:
        D.resolve_id(root, long_id)
    assert len(str(e.value)) < 200


def test_a_foreign_host_header_is_refused(root):
    app = A.create_app(root)
    c = app.server.test_client()
    for host in ("evil.example", "evil.example:8050", "127.0.0.1.evil.example"):
        r = c.get("/", headers={"Host": host})
        assert r.status_code == 403 and "Host" in r.get_data(as_text=True), host
        assert _post(c, _body(app, "episode-data.data", _step_inputs(GOOD)), headers={"Host": host}).status_code == 403
    for host in ("localhost:8050", "127.0.0.1:8050", "[::1]:8050", "LOCALHOST"):
        assert c.get("/", headers={"Host": host}).status_code == 200, host
    wide = A.create_app(root, host="0.0.0.0", allow_hosts=["studio.lab.example"])
    assert wide.server.test_client().get("/", headers={"Host": "studio.lab.example:8050"}).status_code == 200
    assert wide.server.test_client().get("/", headers={"Host": "evil.example"}).status_code == 403


def test_a_non_loopback_host_prints_a_warning(capsys, tmp_path):
    assert G.warn_if_exposed("0.0.0.0", tmp_path) and "not a loopback address" in capsys.readouterr().err
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert not G.warn_if_exposed(host, tmp_path)
    assert capsys.readouterr().err == ""


# ------------------------------------------------------------------ malformed arguments
@pytest.mark.parametrize(
    "first,inputs,field",
    [
        ("agent-data.data", _step_inputs(GOOD, head="999"), "head.value"),
        ("step.max", _step_inputs(GOOD, step="abc"), "step.value"),
        ("agent-data.data", _step_inputs(GOOD, agent=[1]), "agent.value"),
        ("episode-data.data", _step_inputs({"rid": GOOD}), "focus.value"),
        ("episode-data.data", _step_inputs([GOOD]), "focus.value"),
        (
            "timeline-graph.figure",
            {"focus.value": GOOD, "agent.value": 0, "head.value": {"h": 1}, "version.data": None},
            "head.value",
        ),
        ("version.data", {"selected.data": {"a": GOOD}, "listing-sig.data": None}, "selected.data"),
        ("version.data", {"selected.data": [[GOOD]], "listing-sig.data": None}, "selected.data"),
        (
            "progress.children",
            {"version.data": {"ids": [{"x": 1}]}, "method.value": "pca", "progress-tick-ask.data": 0},
            "version.data",
        ),
    ],
)
def test_malformed_callback_arguments_get_a_clear_400(root, first, inputs, field):
    app = A.create_app(root)
    c = app.server.test_client()
    r = _post(c, _body(app, first, inputs))
    text = r.get_data(as_text=True)
    assert r.status_code == 400 and field in text and len(text.splitlines()) == 1, text


def test_a_head_the_recording_lacks_falls_back_to_the_mean(root):
    app = A.create_app(root)
    c = app.server.test_client()
    r = _post(c, _body(app, "agent-data.data", _step_inputs(GOOD, head="9")))  # the trace has 4 heads
    assert r.status_code == 200
    bars = r.get_json()["response"]["agent-data"]["data"]["bars"]  # drawn by the page while on screen
    assert "mean over 4 heads" in json.dumps(bars["title"]) and "mean over 4 heads" in json.dumps(bars["template"])


# ------------------------------------------------------------------ the process
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# a server whose timeline view is stuck in native code that holds the interpreter lock (the
# regular expression engine does not release it), as the JSON encoding of a gigantic figure is
STUCK_SERVER = r"""
import re, sys
from flask import has_request_context, request
from viz_app.dashboard import figures
real = figures.timeline_figure
def stuck(*a, **k):
    # stuck in callbacks only: the page itself (its layout carries the first view) still loads
    if has_request_context() and request.path.endswith("/_dash-update-component"):
        return re.match(r"(a+)+$", "a" * 40 + "b")
    return real(*a, **k)
figures.timeline_figure = stuck
from mcrr_core.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _wait_http(port, proc, timeout=90):
    import urllib.request

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise AssertionError("server did not start")


def _post_timeline(port, focus):
    """Post the timeline callback without waiting for the answer (the view is stuck)."""
    app = A.create_app(Path("."))
    body = json.dumps(
        _body(
            app,
            "timeline-graph.figure",
            {"focus.value": focus, "agent.value": 0, "head.value": "mean", "version.data": None},
        )
    ).encode()
    s = socket.create_connection(("127.0.0.1", port))
    s.sendall(
        b"POST /_dash-update-component HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        + f"Content-Length: {len(body)}\r\n\r\n".encode()
        + body
    )
    return s


@pytest.fixture(scope="module")
def demo_checkpoint(tmp_path_factory):
    import torch

    from mcrr_core.learn.fresh import save_untrained_checkpoint

    torch.set_num_threads(1)
    return save_untrained_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "fresh", source_tasks=("2s3z",), hidden=16, heads=2, mixer_embed=8
    )


@pytest.mark.parametrize("command", ["dashboard", "demo"])
def test_sigterm_stops_the_server_within_two_seconds_even_with_a_stuck_callback(root, command, demo_checkpoint):
    port = _free_port()
    args = [command, "--recordings", str(root), "--port", str(port)]
    if command == "demo":
        args += ["--checkpoint", str(demo_checkpoint)]
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", STUCK_SERVER, *args],
        env=env,
        cwd=str(root),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait_http(port, proc, timeout=240 if command == "demo" else 90)
        socks = [_post_timeline(port, GOOD) for _ in range(2)]
        time.sleep(1.5)  # the callbacks are inside the regex by now
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            pass
        assert proc.poll() is not None, "still serving 2 s after SIGTERM"
        assert time.monotonic() - t0 < 2.5
        for s in socks:
            s.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_a_port_out_of_range_is_a_one_line_error():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for command in ("dashboard", "demo"):
        r = subprocess.run(
            [sys.executable, "-m", "mcrr_core.cli", command, "--port", "99999"],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert "expected a port from 1 to 65535, got '99999'" in r.stderr.strip().splitlines()[-1]


def test_a_killed_rrd_replay_leaves_no_part_folder_after_the_next_write(tmp_path, demo_checkpoint):
    """kill -9 while `mcrr replay --rrd` writes episode parts; the same command again removes
    the abandoned `.replay.rrd.*` folder and writes the .rrd."""
    out = tmp_path / "rec"
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "mcrr_core.cli",
        "replay",
        str(demo_checkpoint),
        "--task",
        "2s3z",
        "--out",
        str(out),
        "--rrd",
    ]
    proc = subprocess.Popen(cmd + ["--episodes", "50"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not list(out.glob(".replay.rrd.*/*.rrd")):
            assert proc.poll() is None
            time.sleep(0.1)
        assert list(out.glob(".replay.rrd.*/*.rrd")), "no episode part written"
    finally:
        proc.kill()
        proc.wait()
    assert list(out.glob(".replay.rrd.*")) and not (out / "replay.rrd").exists()
    r = subprocess.run(cmd + ["--episodes", "1"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert list(out.glob(".replay.rrd.*")) == [] and (out / "replay.rrd").stat().st_size > 0


def test_an_empty_host_is_refused_not_bound_to_every_interface(tmp_path):
    """`--host ""` would make the server listen on every interface; it is an error instead, both
    on the command line and through run_dashboard; the default stays 127.0.0.1."""
    import argparse

    from viz_app.plugin import add_server_arguments

    p = argparse.ArgumentParser()
    add_server_arguments(p)
    assert p.parse_args([]).host == "127.0.0.1"
    with pytest.raises(argparse.ArgumentTypeError, match="empty --host would bind every interface"):
        G.bind_address("  ")
    with pytest.raises(SystemExit, match="host '': expected an address to bind"):
        A.run_dashboard(str(tmp_path), host="")
