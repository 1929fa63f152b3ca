"""A clean stop on SIGINT (Ctrl-C) or SIGTERM (``timeout``, a scheduler's preemption): the
training driver ends the run after the epoch in flight, with its evaluation, checkpoint and
policy files, instead of losing what it trained since the last checkpoint."""

from __future__ import annotations

import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopOnSignal:
    """Context manager. While it is active (in the main thread, and ``enabled``), the first SIGINT
    or SIGTERM sets ``signum`` instead of stopping the process; a second one acts as it would have
    without this (KeyboardInterrupt, or termination). On exit the previous handlers are back."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.signum, self._previous = enabled, None, {}

    def __enter__(self) -> StopOnSignal:
        if self.enabled and threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in SIGNALS}
        return self

    def __exit__(self, *exc_info):
        for s, handler in self._previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame):
        if self.requested:
            self.__exit__()
            signal.raise_signal(signum)
            return
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: stopping after this epoch (evaluation, checkpoint, policy files); "
            f"send it again to stop at once",
            file=sys.stderr,
            flush=True,
        )
