"""What a run gives, one type for both worlds: the platoon's metrics and its per-step record
(:class:`sim_harness.model.trace.Trace`), and for a live run what only it has (``live``).

The onset a result's metrics split at is the link's: in virtual time the configured one
(when the target passed the onset point or time, from the world's truth); live, the first
falsified beacon the target received (the rig knows nothing else of the injector).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sim_harness.model.platoon import Link, ModeSource, Platoon, RunMetrics, StepRecord
from sim_harness.model.trace import Trace, TraceRecorder


@dataclass(frozen=True, slots=True)
class LivePart:
    """What only a live run has: the radio's counts per link, the daemons' heartbeats and
    mode frames, and the wall clock's lateness."""

    links: dict[tuple[int, int], Any]  # (sender, receiver) -> harness.LinkStats
    heartbeat_gaps: dict[int, list[list[float | None]]]
    mode_frames: dict[int, int]
    mode_frames_rejected: dict[int, int]
    late_steps: int  # steps that started more than one period late (caught up)
    max_lag_s: float
    startup_s: float  # from the first beacon to every daemon in CACC
    start_wall_s: float  # time.time() at scenario time 0 (the medium's events are wall times)


@dataclass(frozen=True, slots=True)
class RunResult:
    collided: bool
    collision_time_s: float | None
    onset_time_s: float | None  # the onset the metrics split at (the module's docstring)
    end_time_s: float
    min_gap_m: float  # over every follower pair, the whole run
    min_gap_target_m: float  # of the target (attacked) vehicle to its predecessor
    min_gap_by_pair_m: dict[str, float]  # "3:2": vehicle 3 to vehicle 2
    fallback_fraction_pre_onset: float  # of the target vehicle
    fallback_fraction_post_onset: float
    # of those: out of CACC for beacon loss, and by the guard's choice
    fallback_fraction_loss_pre_onset: float
    fallback_fraction_guard_pre_onset: float
    fallback_fraction_loss_post_onset: float
    fallback_fraction_guard_post_onset: float
    first_fallback_after_onset_s: float | None  # seconds after onset
    first_report_after_onset_s: float | None
    mode_switches: int  # CACC <-> ACC/FAULT changes of the target vehicle (chattering)
    mode_switches_by_vehicle: dict[str, int]
    trace: Trace | None
    # per follower: max and RMS spacing error, speed amplification; and string_stable
    string_stability: dict[str, object] = field(default_factory=dict)
    # the target's detector, cycle by cycle where it scored: tp/fp/fn/tn against whether
    # the attacker's beacons reached it that cycle (or it held one from its predecessor)
    detection_counts: dict[str, int] = field(default_factory=dict)
    rejects: dict[str, int] = field(default_factory=dict)  # the target core's, by reason
    live: LivePart | None = None  # a live run's own part

    @property
    def fallback_fractions(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in FALLBACK_FRACTIONS}


FALLBACK_FRACTIONS = ("fallback_fraction_loss_pre_onset", "fallback_fraction_guard_pre_onset",
                      "fallback_fraction_loss_post_onset",
                      "fallback_fraction_guard_post_onset")


def step_recorder(n_vehicles: int, target: int) -> tuple[TraceRecorder, StepRecord]:
    """The per-step record of a run, one for both worlds: a recorder and the function
    :func:`sim_harness.model.platoon.drive` calls each step (the truth of the platoon, the
    link's truth of the target's beacons, the target's mode and what decided it)."""
    recorder = TraceRecorder(n_vehicles)
    i = target - 1

    def record(platoon: Platoon, link: Link, modes: ModeSource) -> None:
        recorder.add(platoon.t_s, platoon.x, platoon.v, platoon.gaps, platoon.modes,
                     platoon.modes[i], link.truth_offset_mps(target), link.attacker_p(),
                     modes.outputs_of(target), modes.reason(target))

    return recorder, record


def result_of(platoon: Platoon, outcome: str, trace: Trace | None, onset_time_s: float | None,
              detection_counts: dict[str, int] | None = None,
              rejects: dict[str, int] | None = None, live: LivePart | None = None
              ) -> RunResult:
    """The result of a run ``drive`` ended with ``outcome``, from the platoon's metrics."""
    m: RunMetrics = platoon.metrics
    return RunResult(
        collided=outcome == "collided", collision_time_s=m.collision_time_s,
        onset_time_s=onset_time_s, end_time_s=platoon.k * platoon.dt_s,
        min_gap_m=m.min_gap_m, min_gap_target_m=m.min_gap_target_m,
        min_gap_by_pair_m=m.pairs(), fallback_fraction_pre_onset=m.fallback_fraction_pre_onset,
        fallback_fraction_post_onset=m.fallback_fraction_post_onset, **m.fallback_fractions(),
        first_fallback_after_onset_s=m.first_fallback_after_onset_s,
        first_report_after_onset_s=m.first_report_after_onset_s,
        mode_switches=m.mode_switches, mode_switches_by_vehicle=m.switches(), trace=trace,
        string_stability=platoon.string.summary(),
        detection_counts=detection_counts or {}, rejects=rejects or {}, live=live)
