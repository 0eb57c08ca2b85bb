"""SIGTERM and Ctrl-C as a request to stop training at the next iteration boundary."""

from __future__ import annotations

import signal
import threading


class StopOnSignal:
    """Turns SIGTERM / SIGINT into a request to stop at the next iteration boundary."""

    def __init__(self):
        self.requested: str | None = None
        self._previous = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):
        self.requested = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False
