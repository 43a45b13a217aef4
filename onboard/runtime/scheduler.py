"""The rate keeper: absolute deadlines, lateness, misses and skipped deadlines of a periodic
loop, on a clock it is given (the monotonic clock, or a test's fake one).

Deadline k is ``start + k * period``: the loop never drifts. A cycle that ends after the
next deadline has missed its own (it overran its period); the deadlines that passed while
it ran are skipped rather than caught up in a burst, so a stall of 3 periods costs one miss
and 2 skipped deadlines, and the loop resumes on the grid.

The lead (``lead_ns``) wakes the loop that long before each deadline: a ``warm`` callback
may use it (rerun the last cycle to bring the caches back), then the rest is busy-waited,
since a hot core wakes on time and a sleeping one may not.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_ns(self, ns: int) -> None: ...

    def spin_until(self, ns: int) -> None: ...


class MonotonicClock:
    """The host's monotonic clock; sleeps are time.sleep, spins are busy waits."""

    now_ns = staticmethod(time.monotonic_ns)

    @staticmethod
    def sleep_ns(ns: int) -> None:
        time.sleep(ns / 1e9)

    @staticmethod
    def spin_until(ns: int) -> None:
        now = time.monotonic_ns
        while now() < ns:
            pass


class FakeClock:
    """A clock that moves only when told to (``advance``) or slept on: for tests."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t_ns = start_ns

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_ns(self, ns: int) -> None:
        self.t_ns += max(0, ns)

    def spin_until(self, ns: int) -> None:
        self.t_ns = max(self.t_ns, ns)

    def advance(self, ns: int) -> None:
        self.t_ns += ns


class RateKeeper:
    def __init__(self, period_ns: int, clock: Clock, lead_ns: int = 0,
                 warm: Callable[[], None] | None = None) -> None:
        if period_ns <= 0 or not 0 <= lead_ns < period_ns:
            raise ValueError(f"period {period_ns} ns and lead {lead_ns} ns: need "
                             "0 <= lead < period")
        self.period_ns = period_ns
        self.lead_ns = lead_ns
        self.clock = clock
        self.warm = warm
        self.start_ns = clock.now_ns()
        self.k = 0  # the index of the next deadline
        self.deadline_ns = self.start_ns
        self.misses = 0
        self.skipped = 0

    def wait(self) -> int:
        """Until the next deadline (sleep, warm, spin); how late the loop woke, in ns."""
        clock = self.clock
        deadline = self.start_ns + self.k * self.period_ns
        self.deadline_ns = deadline
        remaining = deadline - self.lead_ns - clock.now_ns()
        if remaining > 0:
            clock.sleep_ns(remaining)
        if self.lead_ns:
            if self.warm is not None:
                self.warm()
            clock.spin_until(deadline)
        return clock.now_ns() - deadline

    def done(self) -> bool:
        """The cycle started at the last deadline has ended: whether it missed (ended after
        the next deadline); the deadlines that passed meanwhile are skipped."""
        end = self.clock.now_ns()
        missed = end > self.deadline_ns + self.period_ns
        if missed:
            self.misses += 1
        self.k += 1
        # deadlines that passed while the cycle ran (start + j * period < end, j >= k)
        behind = -(-(end - self.start_ns) // self.period_ns) - self.k
        if behind > 0:  # do not try to catch up with cycles whose time has passed
            self.skipped += behind
            self.k += behind
        return missed

    def elapsed_s(self) -> float:
        return (self.clock.now_ns() - self.start_ns) / 1e9
