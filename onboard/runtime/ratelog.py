"""Log lines for things that can happen every cycle (a rejected frame, a failed send): one
line per reason per interval, with how many were suppressed."""

from __future__ import annotations

import logging
import time


class RateLimitedLog:
    """One line per reason per ``interval_s``, with how many were suppressed."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, message: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.interval_s:
            n = self._suppressed.pop(key, 0)
            self.logger.warning(message + (" (%d more since the last report)" if n else ""),
                                *args, *((n,) if n else ()))
            self._last[key] = now
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
