"""What the running daemon says about itself: each mode change with its reason (at most a
few lines a second, with a count of those left out), and when no beacon or no sensor frame
has arrived for a second, and when they come back."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from onboard.core.cycle import CycleOutputs, CycleState
from onboard.core.messages import Mode, Reason

log = logging.getLogger(__name__)

SILENCE_S = 1.0  # a stream quiet this long is worth a line
MODE_LINES_PER_S = 10  # mode changes logged a second at most (the sample policy chatters)


@dataclass
class _Stream:
    name: str
    quiet_since_s: float | None = None  # since when nothing has arrived
    reported: bool = False


class Monitor:
    def __init__(self, t0_s: float, beacon_keys: list[str], can_channel: str) -> None:
        self._mode: Mode | None = None
        self._window_s = t0_s
        self._lines = 0
        self._suppressed = 0
        self._streams = {
            "beacons": _Stream(f"beacon (on {', '.join(beacon_keys)})"),
            "radar": _Stream(f"radar frame (RADAR_TRACK on {can_channel})"),
            "ego": _Stream(f"ego frame (EGO_STATE on {can_channel})"),
        }
        self._t0_s = t0_s

    def __call__(self, state: CycleState, out: CycleOutputs, now_s: float) -> None:
        self._mode_change(out, now_s)
        newest = {"beacons": max((b.sent_s for b in (state.pred, state.leader) if b), default=None),
                  "radar": None if state.radar is None else state.radar.t_s,
                  "ego": None if state.ego is None else state.ego.t_s}
        for key, last in newest.items():
            self._watch(self._streams[key], last, now_s)

    def _mode_change(self, out: CycleOutputs, now_s: float) -> None:
        if out.mode is self._mode:
            return
        previous, self._mode = self._mode, out.mode
        if now_s - self._window_s >= 1.0:
            if self._suppressed:
                log.info("(%d more mode changes in the last second)", self._suppressed)
            self._window_s, self._lines, self._suppressed = now_s, 0, 0
        if self._lines >= MODE_LINES_PER_S:
            self._suppressed += 1
            return
        self._lines += 1
        reason = Reason(out.reason)
        log.info("mode %s -> %s (%s)", "start" if previous is None else previous.name,
                 out.mode.name, reason.name if reason else "no reason: all inputs fine")

    def _watch(self, stream: _Stream, last_s: float | None, now_s: float) -> None:
        arrived_recently = last_s is not None and now_s - last_s < SILENCE_S
        if arrived_recently:
            if stream.reported:
                quiet = now_s - (stream.quiet_since_s or now_s)
                log.info("%s arriving again, after %.1f s without", stream.name.split(" (")[0],
                         quiet)
            stream.quiet_since_s, stream.reported = None, False
            return
        if stream.quiet_since_s is None:
            stream.quiet_since_s = self._t0_s if last_s is None else last_s
        if not stream.reported and now_s - stream.quiet_since_s >= SILENCE_S:
            log.warning("no %s for %.0f s%s", stream.name, now_s - stream.quiet_since_s,
                        "" if last_s is not None else " since start")
            stream.reported = True
