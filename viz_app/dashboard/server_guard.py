"""What the dashboard server accepts, and how it stops: the request guard.

The dashboard reads files under one recordings root and answers any page that can reach its
port, so every request passes these checks (limits in `Limits`, documented in
docs/dashboard-security.md):

* ids: a recording id is the canonical relative POSIX path of a trace that the current listing
  of the root holds (`check_id`): `./a/x`, `a//x`, `a/./x`, absolute paths, `..` and ids longer
  than `id_chars` are refused, so one file has exactly one id (and one projection cache key).
* size: request bodies over `body_bytes` are refused (413) before they are parsed; at most
  `ids_per_request` recordings in one selection or projection.
* Host: the Host header must name the address the server is bound to (a loopback name when it is
  bound to loopback), so a page on another site cannot reach it through DNS rebinding (403).
* arguments: the inputs and states of a callback request are type- and range-checked against
  `ARGUMENT_RULES` (component id, property) -> rule; a malformed one is answered 400 with a
  one-line message naming it, not a 500. Values that depend on a recording (an attention head
  the trace lacks) are clamped by the callbacks (`head_choice`).
* time: a callback that runs past `callback_s` is stopped by an exception raised in its thread
  (`CallbackDeadline`) and answered 503, so a request cannot hold the server indefinitely.
* disk: projection cache files under the root are kept under `projection_cache_bytes`, the
  oldest deleted first (`prune_projection_cache`).
* stop: SIGTERM / SIGINT exit the process at once (`install_stop_handlers`); a watcher process
  that learns of the signal through the interpreter's wakeup fd (written by the C-level signal
  handler, without the interpreter lock) kills the server `stop_grace_s` later if it is still
  alive, so a callback stuck in native code holding the lock cannot keep it serving.
"""

from __future__ import annotations

import ctypes
import functools
import ipaddress
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mcrr_core.replay.trace import TRACE_SUFFIX

__all__ = [
    "Limits",
    "LIMITS",
    "UnsafePath",
    "BadArgument",
    "CallbackTimeout",
    "short",
    "check_id",
    "listed_ids",
    "id_list",
    "head_choice",
    "install_request_guard",
    "prune_projection_cache",
    "port_number",
    "is_loopback",
    "warn_if_exposed",
    "install_stop_handlers",
    "ARGUMENT_RULES",
]


@dataclass(frozen=True)
class Limits:
    body_bytes: int = 1 << 20  # a callback request (the page's largest is a few kB)
    id_chars: int = 512  # a recording id (relative path)
    ids_per_request: int = 16  # recordings in one selection / projection
    callback_s: float = 20.0  # one callback's run time
    projection_cache_bytes: int = 256 << 20  # all projection cache files under the root
    listing_ttl_s: float = 1.0  # how long a listing of the root is reused
    stop_grace_s: float = 1.0  # SIGTERM -> forced exit after this long


LIMITS = Limits()


class UnsafePath(ValueError):
    """A recording id that does not name a trace inside the recordings root."""


class BadArgument(ValueError):
    """A malformed callback argument; answered 400 with this one-line message."""


class CallbackTimeout(BaseException):
    """Raised inside a callback's thread when it runs past its deadline. A BaseException, so a
    library's `except Exception` does not swallow it."""


def short(value, n: int = 60) -> str:
    """repr(value), cut to n characters: what an error message may echo of a client's input."""
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


# ------------------------------------------------------------------ recording ids
_LISTINGS: dict[str, tuple[float, frozenset]] = {}
_LISTINGS_LOCK = threading.Lock()


def listed_ids(root, max_age_s: float | None = None) -> frozenset:
    """The ids of every trace file under root (paths only, no header read), as the browser
    lists them: symlinks leading out of the root excluded. Reused for `listing_ttl_s`."""
    base = Path(root).resolve()
    max_age = LIMITS.listing_ttl_s if max_age_s is None else max_age_s
    key = str(base)
    now = time.monotonic()
    with _LISTINGS_LOCK:
        got = _LISTINGS.get(key)
        if got is not None and now - got[0] <= max_age:
            return got[1]
    ids = set()
    if base.is_dir():
        for p in base.rglob(f"*{TRACE_SUFFIX}"):
            try:
                if p.is_file() and p.resolve().is_relative_to(base):
                    ids.add(p.relative_to(base).as_posix())
            except (OSError, ValueError):
                continue
    out = frozenset(ids)
    with _LISTINGS_LOCK:
        _LISTINGS[key] = (time.monotonic(), out)
    return out


def canonical_id(rid) -> str:
    """rid if it is a canonical relative POSIX path of a trace file; UnsafePath otherwise."""
    if not isinstance(rid, str) or not rid:
        raise UnsafePath(f"refused recording id {short(rid)}: not a relative trace path")
    if len(rid) > LIMITS.id_chars:
        raise UnsafePath(f"refused recording id {short(rid)}: longer than {LIMITS.id_chars} characters")
    if any(ord(c) < 32 for c in rid) or "\\" in rid:
        raise UnsafePath(f"refused recording id {short(rid)}: control characters or backslashes")
    if rid.startswith("/") or os.path.isabs(rid):
        raise UnsafePath(f"refused recording id {short(rid)}: outside the recordings root")
    parts = rid.split("/")
    if ".." in parts:
        raise UnsafePath(f"refused recording id {short(rid)}: outside the recordings root")
    if any(p in ("", ".") for p in parts):
        canonical = "/".join(p for p in parts if p not in ("", "."))
        raise UnsafePath(f"refused recording id {short(rid)}: not canonical (the listing calls it {short(canonical)})")
    if not rid.endswith(TRACE_SUFFIX):
        raise UnsafePath(f"refused recording id {short(rid)}: not a {TRACE_SUFFIX} file")
    return rid


def check_id(root, rid) -> str:
    """rid if it is canonical and the current listing of root holds it; UnsafePath otherwise.
    An id missing from the reused listing is looked up in a fresh one, so a trace written
    since is found."""
    canonical_id(rid)
    if rid in listed_ids(root) or rid in listed_ids(root, max_age_s=0.0):
        return rid
    raise UnsafePath(f"recording {short(rid)} no longer exists (not in the listing of the recordings root)")


def id_list(ids, what: str = "selection") -> list:
    """A list of ids as the page sends it (None -> []); BadArgument if not a list of strings
    or longer than `ids_per_request`."""
    if ids is None:
        return []
    if not isinstance(ids, list) or not all(isinstance(i, str) for i in ids):
        raise BadArgument(f"{what}: expected a list of recording ids, got {short(ids)}")
    if len(ids) > LIMITS.ids_per_request:
        raise BadArgument(f"{what}: {len(ids)} recordings, at most {LIMITS.ids_per_request} at once")
    return ids


def head_choice(head, n_heads: int) -> str:
    """The attention-head choice for a recording with n_heads heads: 'mean', 'all' or a head
    index it has; anything else (a stale choice from another recording) falls back to 'mean'."""
    if head in ("mean", "all"):
        return head
    if isinstance(head, str) and head.isdigit() and int(head) < n_heads:
        return head
    return "mean"


# ------------------------------------------------------------------ callback arguments
def _int_rule(lo: int, hi: int):
    def check(v):
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v != int(v):
            return f"expected an integer, got {short(v)}"
        if not lo <= v <= hi:
            return f"expected an integer from {lo} to {hi}, got {short(v)}"
        return None

    return check


def _text_rule(max_chars: int = 64, choices=None):
    def check(v):
        if v is None:
            return None
        if not isinstance(v, str) or len(v) > max_chars:
            return f"expected a short text, got {short(v)}"
        if choices is not None and v not in choices:
            return f"expected one of {', '.join(choices)}, got {short(v)}"
        return None

    return check


def _head_rule(v):
    if v is None or v in ("mean", "all"):
        return None
    if isinstance(v, str) and v.isdigit() and len(v) <= 3 and int(v) < 64:
        return None
    return f"expected 'mean', 'all' or a head number (0-63), got {short(v)}"


def _id_rule(v):
    if v is None:
        return None
    if not isinstance(v, str):
        return f"expected a recording id (text), got {short(v)}"
    if len(v) > LIMITS.id_chars:
        return f"recording id longer than {LIMITS.id_chars} characters"
    return None


def _ids_rule(v):
    try:
        id_list(v, "recordings")
    except BadArgument as e:
        return str(e)
    return None


def _options_rule(v):
    if v is None:
        return None
    if not isinstance(v, list) or len(v) > 16 or not all(isinstance(x, str) and len(x) <= 64 for x in v):
        return f"expected a list of option names, got {short(v)}"
    return None


def _object_rule(v):
    if v is None or isinstance(v, dict):
        if isinstance(v, dict) and "ids" in v:
            return _ids_rule(v["ids"])
        return None
    return f"expected an object, got {short(v)}"


def _list_rule(v):
    return None if v is None or isinstance(v, list) else f"expected a list, got {short(v)}"


_COUNT = _int_rule(0, 2**53)
# (component id, property) -> rule(value) -> None or what is wrong. Components of the page's
# layout (app.py); an id not listed here is passed to its callback unchecked.
ARGUMENT_RULES = {
    ("step", "value"): _int_rule(0, 10**6),
    ("step", "max"): _int_rule(0, 10**6),
    ("agent", "value"): _int_rule(0, 1024),
    ("head", "value"): _head_rule,
    ("trail", "value"): _int_rule(0, 1000),
    ("focus", "value"): _id_rule,
    ("selected", "data"): _ids_rule,
    ("version", "data"): _object_rule,
    ("proj", "data"): _object_rule,
    ("listing-sig", "data"): _list_rule,
    ("method", "value"): _text_rule(16),
    ("colour", "value"): _text_rule(32),
    ("compare-colour", "value"): _text_rule(32),
    ("map-opts", "value"): _options_rule,
    ("follow", "value"): _options_rule,
    ("compare-alive", "value"): _options_rule,
    ("poll", "n_intervals"): _COUNT,
    ("progress-tick", "n_intervals"): _COUNT,
    ("poll-ask", "data"): _COUNT,  # the paced ticks (assets/paced_poll.js)
    ("progress-tick-ask", "data"): _COUNT,
    ("play-tick", "n_intervals"): _COUNT,
    ("play", "n_clicks"): _COUNT,
    ("play-tick", "disabled"): lambda v: (
        None if v is None or isinstance(v, bool) else f"expected true or false, got {short(v)}"
    ),
}
PATTERN_RULES = {
    ("rec-row", "n_clicks"): _COUNT,
    ("rec-row", "id"): lambda v: None if v is None or isinstance(v, dict) else "expected an id object",
}


def _check_item(item) -> str | None:
    """One entry of a callback request's inputs/state: None when fine, else what is wrong."""
    if isinstance(item, list):  # a pattern-matching (ALL) input: a list of entries
        if len(item) > 4096:
            return "too many pattern-matched components"
        for sub in item:
            bad = _check_item(sub)
            if bad:
                return bad
        return None
    if not isinstance(item, dict):
        return f"malformed callback request entry {short(item)}"
    cid, prop = item.get("id"), item.get("property")
    if isinstance(cid, dict):
        rid = cid.get("rid")
        if rid is not None and (not isinstance(rid, str) or len(rid) > LIMITS.id_chars):
            return f"recording row id {short(rid)}: expected a recording id"
        rule = PATTERN_RULES.get((cid.get("type"), prop))
        name = f"{cid.get('type')}.{prop}"
    elif isinstance(cid, str):
        rule = ARGUMENT_RULES.get((cid, prop))
        name = f"{cid}.{prop}"
    else:
        return f"malformed component id {short(cid)}"
    if rule is None:
        return None
    bad = rule(item.get("value"))
    return f"{name}: {bad}" if bad else None


def check_callback_request(body) -> None:
    """BadArgument (one line) if a /_dash-update-component body is malformed."""
    if not isinstance(body, dict):
        raise BadArgument("callback request: expected a JSON object")
    for field in ("inputs", "state"):
        entries = body.get(field, [])
        if not isinstance(entries, list):
            raise BadArgument(f"callback request: {field} must be a list")
        for item in entries:
            bad = _check_item(item)
            if bad:
                raise BadArgument(f"bad callback argument {bad}")


# ------------------------------------------------------------------ deadline of a callback
_set_async_exc = ctypes.pythonapi.PyThreadState_SetAsyncExc
_set_async_exc.argtypes = [ctypes.c_ulong, ctypes.py_object]
_set_async_exc.restype = ctypes.c_int


class CallbackDeadline:
    """Raises CallbackTimeout in a thread that is still inside an armed section after `seconds`
    (one watchdog thread for all of them). The exception arrives at the thread's next Python
    instruction: a loop over a huge range stops, a single native call finishes first."""

    def __init__(self, seconds: float):
        self.seconds = float(seconds)
        self._cond = threading.Condition()
        self._armed: dict[int, list] = {}  # token -> [thread id, deadline, fired]
        self._next = 0
        self._watcher: threading.Thread | None = None

    def arm(self) -> int:
        with self._cond:
            self._next += 1
            token = self._next
            self._armed[token] = [threading.get_ident(), time.monotonic() + self.seconds, False]
            if self._watcher is None:
                self._watcher = threading.Thread(target=self._watch, name="mcrr-callback-deadline", daemon=True)
                self._watcher.start()
            self._cond.notify()
            return token

    def disarm(self, token: int) -> bool:
        """Leave the armed section; True when the deadline had fired (a pending exception is cleared)."""
        with self._cond:
            entry = self._armed.pop(token, None)
            if entry is not None and entry[2]:
                _set_async_exc(entry[0], ctypes.py_object())  # NULL: drop it if not raised yet
                return True
            return False

    def _watch(self) -> None:
        with self._cond:
            while True:
                now = time.monotonic()
                waiting = [e for e in self._armed.values() if not e[2]]
                for e in waiting:
                    if e[1] <= now:
                        e[2] = True
                        _set_async_exc(e[0], ctypes.py_object(CallbackTimeout))
                pending = [e[1] for e in self._armed.values() if not e[2]]
                self._cond.wait(timeout=max(min(pending) - now, 0.01) if pending else None)


def _with_deadline(view, deadline: CallbackDeadline):
    from flask import Response

    @functools.wraps(view)
    def guarded(*args, **kwargs):
        try:
            token = deadline.arm()
            try:
                return view(*args, **kwargs)
            finally:
                deadline.disarm(token)
        except CallbackTimeout:
            print(
                f"mcrr dashboard: a callback ran past {deadline.seconds:.0f} s and was stopped",
                file=sys.stderr,
                flush=True,
            )
            return Response(
                f"callback stopped: it ran past {deadline.seconds:.0f} s (the recording may be too "
                f"large for this view)",
                status=503,
                mimetype="text/plain",
            )

    return guarded


# ------------------------------------------------------------------ Host header
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


WILDCARD_BINDS = ("0.0.0.0", "::")  # addresses that bind every interface


def allowed_host_names(bind_host: str, extra=()) -> frozenset:
    """Names a Host header may carry for a server bound to bind_host: the loopback names, the
    bound address itself, for a wildcard bind this machine's name and addresses, and extra."""
    names = set(LOOPBACK_NAMES) | {bind_host.strip("[]").lower()} | {e.lower() for e in extra}
    # The server binds 127.0.0.1 unless the user passes --host; only an explicit wildcard --host
    # (which warn_if_exposed warns about) reaches this branch; an empty host is refused earlier
    # (bind_address), so it never binds every interface by accident.
    if bind_host in WILDCARD_BINDS:
        for name in {socket.gethostname(), socket.getfqdn()}:
            names.add(name.lower())
            try:
                names.update(a[4][0] for a in socket.getaddrinfo(name, None))
            except OSError:
                pass
    return frozenset(names)


def _host_name(header: str) -> str:
    """'Example.com:8050' -> 'example.com', '[::1]:8050' -> '::1'."""
    h = header.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


# ------------------------------------------------------------------ the Flask hooks
def install_request_guard(app, bind_host: str = "127.0.0.1", extra_hosts=(), limits: Limits | None = None) -> None:
    """Body limit, Host check, argument checks and the callback deadline on a Dash app's server."""
    from flask import Response, request

    limits = limits or LIMITS
    server = app.server
    server.config["MAX_CONTENT_LENGTH"] = limits.body_bytes
    hosts = allowed_host_names(bind_host, extra_hosts)
    bound = bind_host

    @server.before_request
    def _guard():
        name = _host_name(request.host or "")
        if name not in hosts:
            return Response(
                f"refused: Host {short(name)} is not an address this dashboard serves "
                f"(bound to {bound}; see --allow-host)",
                status=403,
                mimetype="text/plain",
            )
        if request.content_length is not None and request.content_length > limits.body_bytes:
            return Response(
                f"refused: request body of {request.content_length} bytes, at most {limits.body_bytes}",
                status=413,
                mimetype="text/plain",
            )
        if request.method == "POST" and request.path.endswith("/_dash-update-component"):
            body = request.get_json(silent=True)
            check_callback_request(body)
        return None

    @server.errorhandler(BadArgument)
    def _bad_argument(e):
        return Response(str(e), status=400, mimetype="text/plain")

    @server.errorhandler(413)
    def _too_large(_e):
        return Response(f"refused: request body over {limits.body_bytes} bytes", status=413, mimetype="text/plain")

    deadline = CallbackDeadline(limits.callback_s)
    for rule in server.url_map.iter_rules():
        if rule.rule.endswith("/_dash-update-component"):
            server.view_functions[rule.endpoint] = _with_deadline(server.view_functions[rule.endpoint], deadline)
    app._mcrr_deadline = deadline


# ------------------------------------------------------------------ projection cache on disk
PROJECTION_CACHE_GLOB = f"*{TRACE_SUFFIX}.proj-*.npz"


def prune_projection_cache(root, max_bytes: int | None = None) -> list[Path]:
    """Delete the oldest projection cache files under root until they hold at most max_bytes,
    and leftovers of interrupted cache writes older than a minute. Returns the deleted paths."""
    max_bytes = LIMITS.projection_cache_bytes if max_bytes is None else max_bytes
    base = Path(root)
    files, removed = [], []
    now = time.time()
    for p in base.rglob(f"*{TRACE_SUFFIX}.proj-*"):
        try:
            st = p.lstat()
        except OSError:
            continue
        if not p.is_file() or p.is_symlink():
            continue
        if ".npz.tmp-" in p.name:
            if now - st.st_mtime > 60:
                removed.append(p)
            continue
        if p.name.endswith(".npz"):
            files.append((st.st_mtime, st.st_size, p))
    total = sum(f[1] for f in files)
    for _, size, p in sorted(files):
        if total <= max_bytes:
            break
        removed.append(p)
        total -= size
    for p in removed:
        try:
            p.unlink()
        except OSError:
            pass
    return removed


# ------------------------------------------------------------------ command line
def bind_address(text: str) -> str:
    """argparse type (and run_dashboard's check): an address to bind. An empty one would bind
    every interface, so it is refused; a wildcard must be named (0.0.0.0 or ::)."""
    import argparse

    if not isinstance(text, str) or not text.strip():
        raise argparse.ArgumentTypeError(
            "expected an address to bind, e.g. 127.0.0.1 (an empty --host would bind every interface)"
        )
    return text.strip()


def port_number(text: str) -> int:
    """argparse type: a TCP port 1-65535."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port from 1 to 65535, got {text!r}")
    return value


def warn_if_exposed(host: str, root) -> bool:
    """Print a warning when host is not a loopback address; True if it printed one."""
    if is_loopback(host):
        return False
    print(
        f"mcrr dashboard: warning: --host {host} is not a loopback address: anyone who can reach this "
        f"machine on that address can read every recording under {root} (there is no login); "
        f"bind 127.0.0.1 and use an SSH tunnel instead where you can",
        file=sys.stderr,
        flush=True,
    )
    return True


# ------------------------------------------------------------------ stopping
_WATCHER = r"""
import os, signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
parent, grace = int(sys.argv[1]), float(sys.argv[2])
stops = {int(signal.SIGTERM), int(signal.SIGINT)}
while True:
    try:
        got = os.read(0, 64)
    except InterruptedError:
        continue
    if not got:
        break
    if stops & set(got):
        time.sleep(grace)
        if os.getppid() == parent:
            os.kill(parent, signal.SIGKILL)
        break
"""


def install_stop_handlers(label: str = "mcrr dashboard", grace_s: float | None = None) -> subprocess.Popen | None:
    """SIGTERM and SIGINT end the process (main thread only); returns the watcher process."""
    if threading.current_thread() is not threading.main_thread():
        return None
    grace = LIMITS.stop_grace_s if grace_s is None else grace_s

    def _stop(signum, _frame):
        try:
            print(f"{label}: stopped ({signal.Signals(signum).name})", file=sys.stderr, flush=True)
        finally:
            os._exit(0)

    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        watcher = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", _WATCHER, str(os.getpid()), str(grace)], stdin=r, close_fds=True
        )
    finally:
        os.close(r)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    return watcher
