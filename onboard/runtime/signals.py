"""Clean shutdown on SIGTERM and SIGINT, the same for every long-running command."""

from __future__ import annotations

import signal
import threading


def stop_on_signals(event: threading.Event | None = None) -> threading.Event:
    """SIGTERM and SIGINT set ``event`` (a new one if None), which the caller's loop checks;
    nothing else happens in the handler. Call from the main thread."""
    stop = event if event is not None else threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return stop
