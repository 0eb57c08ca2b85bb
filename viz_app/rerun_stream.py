"""Stream replay traces to Rerun: live (spawned viewer, gRPC address) and/or to an .rrd file.

One episode (one Trace) = one Rerun *recording* (application id "mcrr-replay", recording id
"<checkpoint>-<task>-s<seed>-ep<k>"), so the viewer lists every episode of a replay in its
recordings panel and shows each with the same layout (the blueprint belongs to the application
id). Everything is sent column-wise (`rr.send_columns`) on one sequence timeline `step`:

    unit state rows t = 0..T   (state before step t; row T = after the last step)
    per-step rows  t = 0..T-1  (what the agents did at step t, from the state of row t)

The views (entity paths, what each draws) are the modules of viz_app.rerun_views;
docs/replay.md has the full table.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlparse

import rerun as rr

from mcrr_core.replay.trace import Trace

from .rerun_views.attention_view import log_entity_attention, log_mixer_attention
from .rerun_views.blueprint import log_blueprint, make_blueprint
from .rerun_views.info_view import log_episode_info, log_role_profiles
from .rerun_views.map_view import log_attacks, log_border, log_map_attention, log_units
from .rerun_views.paths import APPLICATION_ID, TIMELINE
from .rerun_views.role_names import EpisodeRoles, episode_roles
from .rerun_views.role_view import log_role_view, project_roles, role_caption_markdown
from .rerun_views.series_view import log_episode_series, log_q

DEFAULT_PORT = 9876
SPAWN_WAIT_S = 10.0  # for the spawned viewer's port to open
SPAWN_SETTLE_S = 1.0  # a viewer that cannot open a window exits within ~0.1 s of opening its port
CONNECT_TIMEOUT_S = 2.0

__all__ = [
    "APPLICATION_ID",
    "TIMELINE",
    "log_trace",
    "make_blueprint",
    "make_rerun_sink",
    "RerunSink",
    "RerunSinkError",
    "ViewerUnreachable",
    "recording_id",
    "recording_name",
    "find_rerun_binary",
    "merge_rrd",
    "viewer_url",
]


def recording_id(trace: Trace) -> str:
    h = trace.header
    return f"{h['checkpoint']}-{h['task']}-s{h['seed']}-ep{int(h['episode']):03d}"


def recording_name(trace: Trace) -> str:
    h = trace.header
    return f"{h['checkpoint']} {h['task']} seed {h['seed']} episode {h['episode']}"


def log_trace(
    trace: Trace,
    rec: rr.RecordingStream,
    blueprint: bool = True,
    make_active: bool = True,
    roles: EpisodeRoles | None = None,
) -> None:
    """Log one whole episode column-wise into rec (blueprint first, so the viewer opens laid out).
    roles: the episode's role names (default: profiled with mcrr_core.roles when installed)."""
    roles = episode_roles(trace) if roles is None else roles
    proj = project_roles(trace)
    if blueprint:
        log_blueprint(trace, proj, rec, make_active=make_active)
    rec.send_recording_name(recording_name(trace))
    log_border(trace, rec)
    log_units(trace, rec, roles)
    log_attacks(trace, rec)
    log_map_attention(trace, rec)
    log_role_view(trace, rec, roles)
    log_entity_attention(trace, rec)
    log_mixer_attention(trace, rec)
    log_q(trace, rec)
    log_episode_series(trace, rec)
    log_episode_info(trace, rec, role_caption_markdown(trace, proj), roles)
    log_role_profiles(rec, roles)


# --------------------------------------------------------------------------- sinks


class RerunSinkError(OSError):
    """A Rerun destination that cannot be used; the message is one line saying why and what to do."""


class ViewerUnreachable(RerunSinkError, ConnectionError):
    pass


def find_rerun_binary() -> str | None:
    """The `rerun` viewer binary: the one rerun-sdk ships (rerun_cli/rerun), else `rerun` on PATH.
    The packaged binary comes first: the `rerun` on a venv's PATH is a Python launcher that
    starts the binary as a child, so stopping the launcher would leave the viewer running."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def viewer_url(connect: str) -> str:
    """A port ("9876") or a URL -> the gRPC URL of a viewer or relay (rerun+http://HOST:PORT/relay)."""
    url = str(connect).strip()
    if url.isdigit():
        return f"rerun+http://127.0.0.1:{url}/relay"
    return url


def _host_port(url: str) -> tuple[str, int]:
    p = urlparse(url)
    if p.scheme not in ("rerun", "rerun+http", "rerun+https") or not p.hostname:
        raise RerunSinkError(f"--connect {url!r}: expected a port or rerun+http://HOST:PORT/relay")
    return p.hostname, p.port or (443 if p.scheme == "rerun+https" else DEFAULT_PORT)


def check_reachable(url: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Raise ViewerUnreachable (one line) unless something accepts TCP connections at url's host:port."""
    host, port = _host_port(url)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ViewerUnreachable(
            f"no Rerun viewer at {url} ({reason}); start one there (`rerun`, or `rerun --serve-relay` without a "
            f"display) or write a file with --rrd"
        ) from None


def _port_open(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
        return True
    except OSError:
        return False


def _last_error_line(log: Path) -> str:
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    errors = [ln for ln in lines if ln.startswith("Error") or " ERROR " in ln or "panicked" in ln]
    line = (errors or lines or [""])[-1]
    return re.sub(r"(os error )?at /\S+\.rs:\d+:\s*", "", line)[-300:]  # drop the source location


def spawn_viewer(port: int = DEFAULT_PORT) -> subprocess.Popen:
    """Start the `rerun` viewer binary on port, detached, and check that it stays up; a viewer
    that cannot start (no binary, no display, port taken) is a one-line RerunSinkError."""
    exe = find_rerun_binary()
    if exe is None:
        raise RerunSinkError(
            "--spawn needs the Rerun viewer binary `rerun`, which was not found on PATH or in "
            "the rerun-sdk package; install it with `pip install rerun-sdk` or write a file "
            "with --rrd and open it later"
        )
    if _port_open(port):
        raise RerunSinkError(
            f"--spawn: port {port} is already in use; stream to what listens there with --connect {port}, or stop it"
        )
    log = Path(tempfile.mkstemp(prefix="mcrr-rerun-viewer-", suffix=".log")[1])
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            [exe, "--port", str(port), "--expect-data-soon", "--hide-welcome-screen"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=dict(os.environ, RERUN_APP_ONLY="true"),
            start_new_session=True,
        )
    deadline = time.monotonic() + SPAWN_WAIT_S
    while not _port_open(port):
        if proc.poll() is not None or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    try:
        proc.wait(timeout=SPAWN_SETTLE_S)
    except subprocess.TimeoutExpired:
        if _port_open(port):
            return proc
        proc.terminate()
    why = _last_error_line(log) or f"exit status {proc.returncode}"
    log.unlink(missing_ok=True)
    raise RerunSinkError(
        f"--spawn: the Rerun viewer did not start ({why}); without a display, write a file with "
        f"--rrd and open it in a browser with `rerun --web-viewer FILE.rrd`"
    )


def _move_viewer_to_start(url: str, rec_id: str) -> None:
    """Best effort, in the background: put a viewer's time cursor on step 0 of the recording it
    just received (a plain relay has no viewer to answer; the call then fails quietly)."""

    def run():
        try:
            rr.Viewer.connect(url).set_time(
                TIMELINE, sequence=0, play_state="paused", recording=f"Recording:{APPLICATION_ID}:{rec_id}"
            )
        except Exception:  # noqa: BLE001 - a viewer that cannot be steered still has the data
            pass

    threading.Thread(target=run, daemon=True, name="rerun-cursor").start()


def merge_rrd(parts: list[Path], out: Path) -> None:
    """Several single-recording .rrd files -> one .rrd holding them all (as separate recordings)."""
    exe = find_rerun_binary()
    if exe is None:
        raise RerunSinkError("cannot merge the episode recordings: no `rerun` binary (pip install rerun-sdk)")
    tmp = out.with_name(out.name + ".merging")
    res = subprocess.run([exe, "rrd", "merge", *map(str, parts), "-o", str(tmp)], capture_output=True, text=True)
    if res.returncode != 0 or not tmp.exists():
        raise RerunSinkError(f"rerun rrd merge failed ({res.returncode}): {res.stderr.strip()[-500:]}")
    tmp.replace(out)


def remove_abandoned_parts(rrd: Path) -> list[Path]:
    """Delete the episode part folders `.<rrd name>.<pid>.*` of writers that are no longer
    running (a replay killed before close()), and those of the pid-less form
    `.<rrd name>.<random>` untouched for an hour. Returns the folders removed."""
    removed = []
    for d in rrd.parent.glob(f".{glob.escape(rrd.name)}.*"):
        if not d.is_dir() or d.is_symlink():
            continue
        pid = d.name[len(rrd.name) + 2 :].split(".", 1)[0]
        if pid.isdigit() and "." in d.name[len(rrd.name) + 2 :]:
            try:
                os.kill(int(pid), 0)
                continue  # its writer is alive
            except ProcessLookupError:
                pass
            except PermissionError:
                continue  # alive, another user's
        else:
            try:
                if time.time() - d.stat().st_mtime < 3600:
                    continue
            except OSError:
                continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


class RerunSink:
    """Callable sink: each finished trace becomes one Rerun recording, sent to a file and/or a
    viewer. With several episodes and a file, each episode is written to a part file as it
    ends and the parts are merged into the .rrd on close()."""

    def __init__(
        self,
        rrd: str | None = None,
        connect: str | None = None,
        spawn: bool = False,
        application_id: str = APPLICATION_ID,
        spawn_port: int = DEFAULT_PORT,
    ):
        if not (rrd or connect or spawn):
            raise ValueError("make_rerun_sink: give rrd=FILE, connect=URL or spawn=True")
        self.rrd = Path(rrd) if rrd else None
        self.application_id = application_id
        self.urls: list[str] = []
        self.viewer: subprocess.Popen | None = None
        if connect:
            url = viewer_url(connect)
            check_reachable(url)
            self.urls.append(url)
        if spawn:
            self.viewer = spawn_viewer(spawn_port)
            spawned = f"rerun+http://127.0.0.1:{spawn_port}/relay"
            if spawned not in self.urls:
                self.urls.append(spawned)
        self.parts: list[Path] = []
        self._parts_dir: Path | None = None
        self.n_sent = 0
        self.closed = False
        if self.rrd is not None:
            self.rrd.parent.mkdir(parents=True, exist_ok=True)
            remove_abandoned_parts(self.rrd)
            # the writer's pid in the name: a folder whose writer is gone is an abandoned one
            self._parts_dir = Path(tempfile.mkdtemp(prefix=f".{self.rrd.name}.{os.getpid()}.", dir=self.rrd.parent))

    def __call__(self, trace: Trace) -> None:
        if self.closed:
            raise RerunSinkError("this Rerun sink is closed")
        rec_id = recording_id(trace)
        rec = rr.RecordingStream(self.application_id, recording_id=rec_id, send_properties=True)
        sinks = [rr.GrpcSink(url) for url in self.urls]
        if self._parts_dir is not None:
            part = self._parts_dir / f"episode_{int(trace.header['episode']):03d}_{len(self.parts)}.rrd"
            sinks.append(rr.FileSink(str(part)))
            self.parts.append(part)
        rec.set_sinks(*sinks)
        try:
            # live viewers: activate the layout for the first episode only, so a layout the user
            # changed is not reset by every later episode
            log_trace(trace, rec, blueprint=True, make_active=self.n_sent == 0)
            rec.flush()
        finally:
            rec.disconnect()
        if self.n_sent == 0:
            for url in self.urls:
                _move_viewer_to_start(url, rec_id)
        self.n_sent += 1

    def close(self) -> None:
        """Finish the .rrd: one episode is moved into place, several are merged into one file
        (`rerun rrd merge`, each episode stays its own recording). Idempotent. A spawned viewer
        keeps running (it is the user's window)."""
        if self.closed:
            return
        self.closed = True
        if self.rrd is None or self._parts_dir is None:
            return
        if len(self.parts) == 1:
            self.parts[0].replace(self.rrd)
        elif len(self.parts) > 1:
            try:
                merge_rrd(self.parts, self.rrd)
            except RerunSinkError as e:
                raise RerunSinkError(f"{e}; the episodes are kept as separate files in {self._parts_dir}") from None
        shutil.rmtree(self._parts_dir, ignore_errors=True)


def make_rerun_sink(
    rrd: str | None = None,
    connect: str | None = None,
    spawn: bool = False,
    application_id: str = APPLICATION_ID,
    spawn_port: int = DEFAULT_PORT,
) -> tuple[Callable[[Trace], None], Callable[[], None]]:
    """(sink, close) for replay_checkpoint(..., sinks=[sink]); call close() when the replay ends.

    rrd: write FILE.rrd (all episodes of the replay, one recording each; complete after close()).
    connect: stream to a running viewer or relay, "rerun+http://HOST:9876/relay" or a port; checked
    at once (a one-line ViewerUnreachable if nothing listens).
    spawn: start a local viewer (the `rerun` binary of rerun-sdk) on spawn_port and stream to it;
    a viewer that cannot start (e.g. no display) is a one-line RerunSinkError.
    Any combination works (e.g. a file and a live viewer)."""
    sink = RerunSink(rrd=rrd, connect=connect, spawn=spawn, application_id=application_id, spawn_port=spawn_port)
    return sink, sink.close
