"""The onboard daemon: every 10 ms, V2V and CAN in, the cycle core, the mode command out.

The loop is wiring: drain V2V -> drain CAN -> ``step`` (features, detector, game, policy,
mode) -> guard and send -> monitor. Deadlines are absolute on the monotonic clock, so the
loop never drifts; a cycle that ends after its deadline is a counted, flagged miss.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from onboard.core.config import DetectorRates
from onboard.core.cycle import STAGE_DETECT, STAGE_FEATURES, STAGE_SOLVE, initial_state, step
from onboard.core.messages import CycleInputs, Mode, Reason
from onboard.runtime.beacon_wire import load_keys
from onboard.runtime.can_codec import MODE_ID, CanCodec, clamp_unit
from onboard.runtime.can_edge import CanEdge, open_bus
from onboard.runtime.daemon_config import DaemonConfig
from onboard.runtime.onnx_scorer import OnnxScorer
from onboard.runtime.recorder import Recorder
from onboard.runtime.timing import LatencyHistogram
from onboard.runtime.v2v_edge import V2VEdge

log = logging.getLogger(__name__)

STAGES = ("drain_v2v", "drain_can", "features", "detect", "solve", "decide", "encode_send")
STATE_STARTING, STATE_RUNNING, STATE_DEGRADED, STATE_STOPPING = 0, 1, 2, 3


def process_age_s() -> float:
    """Seconds since this process started (Linux /proc), else since import."""
    try:
        with open("/proc/self/stat") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as fh:
            uptime_s = float(fh.read().split()[0])
        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return time.monotonic() - _IMPORTED


_IMPORTED = time.monotonic()


def mode_frame_values(out: Any) -> dict[str, float]:
    """The mode frame from the cycle's outputs, guarded: nothing non-finite or out of range
    reaches the bus; if anything had to be replaced the frame says FAULT and why."""
    p_acc, ok_p = clamp_unit(out.p_acc)
    score, ok_s = clamp_unit(out.detection.score)
    p_attack, ok_a = clamp_unit(0.0 if out.profile is None else float(out.profile.p_attack))
    mode, reason = out.mode, out.reason
    if not (ok_p and ok_s and ok_a):
        mode, reason = Mode.FAULT, reason | Reason.OUTPUT_GUARD
    return {"mode": int(mode), "reason": int(reason) & 0xFF, "p_acc": p_acc, "score": score,
            "p_attack": p_attack}


@dataclass
class LoopStats:
    stages: dict[str, LatencyHistogram] = field(
        default_factory=lambda: {name: LatencyHistogram() for name in STAGES})
    total: LatencyHistogram = field(default_factory=LatencyHistogram)
    lateness: LatencyHistogram = field(default_factory=LatencyHistogram)
    cycles: int = 0
    deadline_misses: int = 0
    skipped_deadlines: int = 0
    first_cycle_s: float | None = None
    cpu_s: float = 0.0  # the process's CPU time (all threads) over the loop
    wall_s: float = 0.0

    def report(self) -> dict[str, Any]:
        return {"stages": {k: h.summary() for k, h in self.stages.items()},
                "total": self.total.summary(), "wake_lateness": self.lateness.summary(),
                "cycles": self.cycles, "deadline_misses": self.deadline_misses,
                "skipped_deadlines": self.skipped_deadlines,
                "first_cycle_s": self.first_cycle_s,
                "cpu_percent": 100.0 * self.cpu_s / self.wall_s if self.wall_s else 0.0}


MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4


@dataclass(frozen=True, slots=True)
class Realtime:
    """What the loop got of what ``[realtime]`` asked for."""

    sched_fifo: bool = False
    loop_cpu: int | None = None  # the CPU the loop is pinned to
    helper_cpus: tuple[int, ...] = ()  # where the process's other threads were moved
    memory_locked: bool = False
    notes: tuple[str, ...] = ()  # what could not be done, in words

    def to_dict(self) -> dict[str, Any]:
        return {"sched_fifo": self.sched_fifo, "loop_cpu": self.loop_cpu,
                "helper_cpus": list(self.helper_cpus), "memory_locked": self.memory_locked,
                "notes": list(self.notes)}


def _pin(cpu: int, notes: list[str]) -> tuple[int | None, tuple[int, ...]]:
    """The calling thread (the loop) to ``cpu``; every other thread of the process (the zenoh
    runtime's, started with the sessions) to the other CPUs it may use, so none of them
    preempts the loop on its core. Threads they start later inherit that."""
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        notes.append(f"cannot pin to CPU {cpu}: this process may use CPUs {sorted(allowed)}")
        return None, ()
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as err:
        notes.append(f"cannot pin to CPU {cpu}: {err}")
        return None, ()
    helpers = allowed - {cpu}
    if not helpers:
        notes.append(f"CPU {cpu} is the only one this process may use: the zenoh runtime's "
                     "threads share it with the loop")
        return cpu, ()
    loop_tid = threading.get_native_id()
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == loop_tid:
            continue
        try:
            os.sched_setaffinity(int(tid), helpers)
        except OSError:  # a thread that has ended since the listing
            continue
    return cpu, tuple(sorted(helpers))


def lock_memory() -> str | None:
    """mlockall: pages already in and every page faulted in later stay in RAM (no paging
    in the loop); MCL_ONFAULT, so thread stacks are not populated whole. None when done."""
    import ctypes
    import errno

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0:
        return None
    code = ctypes.get_errno()
    if code in (errno.EPERM, errno.ENOMEM):
        return ("cannot lock memory: not permitted or over RLIMIT_MEMLOCK (ulimit -l); run "
                "as root, grant CAP_IPC_LOCK, or raise memlock in limits.conf; running "
                "unlocked")
    return f"cannot lock memory: {os.strerror(code)}; running unlocked"


def apply_realtime(priority: int, cpu: int, lock: bool = False) -> Realtime:
    """Memory locking, pinning and SCHED_FIFO as configured, for the calling thread (the
    loop); what could not be done is in ``notes`` and the loop runs on regardless."""
    notes: list[str] = []
    locked = False
    if lock:
        note = lock_memory()
        locked = note is None
        if note is not None:
            notes.append(note)
    loop_cpu, helpers = _pin(cpu, notes) if cpu >= 0 else (None, ())
    fifo = False
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except PermissionError:
            notes.append(f"SCHED_FIFO priority {priority} not permitted: run as root or grant "
                         "CAP_SYS_NICE (setcap cap_sys_nice+ep on the interpreter); "
                         "running with the normal scheduler")
        except OSError as err:
            notes.append(f"SCHED_FIFO priority {priority} refused: {err}")
    return Realtime(fifo, loop_cpu, helpers, locked, tuple(notes))


class Daemon:
    def __init__(self, cfg: DaemonConfig) -> None:
        self.cfg = cfg
        self.scorer = OnnxScorer(cfg.model, cfg.cycle.window)
        card = self.scorer.card
        self.cycle_cfg = replace(cfg.cycle, rates=DetectorRates(card.tpr, card.fpr))
        self.codec = CanCodec(cfg.can.dbc) if cfg.can.dbc else CanCodec()
        keys = load_keys(cfg.beacon_keys_path) if cfg.beacon_keys_path else None
        self.v2v = V2VEdge(cfg.zenoh, cfg.platoon_id,
                           (self.cycle_cfg.predecessor_id, self.cycle_cfg.leader_id),
                           receiver_id=self.cycle_cfg.vehicle_id, key_template=cfg.beacon_key,
                           beacon_keys=keys)
        try:
            self.bus = open_bus(cfg.can)
        except Exception:
            self.v2v.close()
            raise
        self.can = CanEdge(self.bus, self.codec, cfg.can)
        self.stats = LoopStats()
        self.stop = threading.Event()
        t0 = time.time()
        self.state = initial_state(t0)
        # the card's sha256 is the model's: OnnxScorer has checked them against each other
        header = {"config": cfg.source, "model_path": cfg.model,
                  "model_sha256": card.model_sha256, "t0": t0}
        self.recorder = (Recorder(Path(cfg.record_path), header, cfg.record_max_cycles)
                         if cfg.record_path else None)
        self._closed = False
        self._period_max_ns = 0
        # fault injection (off unless asked for): a set event makes one cycle this slow
        self.stall_request = threading.Event()
        self.stall_s = 0.0
        self.realtime = Realtime()

    def run(self, max_cycles: int | None = None) -> LoopStats:
        self.realtime = apply_realtime(self.cfg.sched_fifo_priority, self.cfg.cpu,
                                       self.cfg.lock_memory)
        for note in self.realtime.notes:
            log.warning("%s", note)
        gc.collect()
        gc.freeze()  # start-up objects leave the collector's view: no 5 ms full passes
        period_ns = int(self.cycle_cfg.period_s * 1e9)
        spin_ns = int(self.cfg.spin_us * 1e3)
        warm_ns = int(self.cfg.warm_us * 1e3)
        lead_ns = max(spin_ns, warm_ns)
        warm_from: tuple[Any, CycleInputs] | None = None
        stats = self.stats
        stages = [stats.stages[name] for name in STAGES]
        marks = [0, 0, 0, 0]
        clock = time.perf_counter_ns
        mono = time.monotonic_ns

        def probe(stage: int) -> None:
            marks[stage] = clock()

        start = mono()
        cpu_start = time.process_time()
        k = 0
        cfg, scorer, state = self.cycle_cfg, self.scorer, self.state
        v2v, can_edge, recorder = self.v2v, self.can, self.recorder
        status_every = self.cfg.status_every
        missed_recently = False
        while not self.stop.is_set() and (max_cycles is None or stats.cycles < max_cycles):
            deadline = start + k * period_ns
            wait = deadline - lead_ns - mono()
            if wait > 0:
                time.sleep(wait / 1e9)
            if warm_from is not None:
                self._warm(*warm_from)
            while lead_ns and mono() < deadline:
                pass  # the last stretch busy: a hot core wakes on time and runs faster
            woke = mono()
            stats.lateness.record(woke - deadline)
            t0 = clock()
            now_s = time.time()
            beacons, v2v_rejects = v2v.drain()
            t1 = clock()
            radar, ego, can_rejects = can_edge.drain(now_s)
            t2 = clock()
            inputs = CycleInputs(now_s, beacons, radar, ego,
                                 tuple(v2v_rejects + can_rejects))
            if warm_ns:
                warm_from = (state, inputs)
            state, out = step(state, inputs, cfg, scorer, probe)
            if self.stall_request.is_set():  # an injected slow cycle (onboard run --fault-stall-ms)
                self.stall_request.clear()
                time.sleep(self.stall_s)
            t3 = clock()
            can_edge.send_mode(mode_frame_values(out))
            if stats.cycles % status_every == 0:
                can_edge.send_status(self._status(state, out, missed_recently))
                missed_recently = False
            t4 = clock()
            for hist, ns in zip(stages, (t1 - t0, t2 - t1, marks[STAGE_FEATURES] - t2,
                                         marks[STAGE_DETECT] - marks[STAGE_FEATURES],
                                         marks[STAGE_SOLVE] - marks[STAGE_DETECT],
                                         t3 - marks[STAGE_SOLVE], t4 - t3), strict=True):
                hist.record(ns)
            stats.total.record(t4 - t0)
            if t4 - t0 > self._period_max_ns:
                self._period_max_ns = t4 - t0
            if stats.first_cycle_s is None:
                stats.first_cycle_s = process_age_s()
            if recorder is not None:
                recorder.add(stats.cycles, inputs, out)
            stats.cycles += 1
            end = mono()
            if end > deadline + period_ns:
                stats.deadline_misses += 1
                missed_recently = True
            k += 1
            behind = (end - start) // period_ns + 1 - k
            if behind > 0:  # do not try to catch up with cycles whose time has passed
                stats.skipped_deadlines += behind
                k += behind
        self.state = state
        stats.cpu_s += time.process_time() - cpu_start
        stats.wall_s += (mono() - start) / 1e9
        return stats

    def _warm(self, state: Any, inputs: CycleInputs) -> None:
        """The last cycle once more, its result dropped: the core is pure, so this only
        brings the code and data of the next cycle back into the caches before its
        deadline (a vCPU that slept comes back cold)."""
        self.v2v.warm()
        self.can.warm()
        _, out = step(state, inputs, self.cycle_cfg, self.scorer)
        self.codec.encode(MODE_ID, mode_frame_values(out), 0)

    def _status(self, state: Any, out: Any, missed: bool) -> dict[str, float]:
        stats = self.stats
        degraded = out.mode is not Mode.CACC and out.reason & (Reason.BEACON_LOSS
                                                               | Reason.RADAR_INVALID)
        return {"state": STATE_DEGRADED if degraded else STATE_RUNNING,
                "deadline_miss": int(missed), "model_loaded": 1,
                "beacons_fresh": int(not out.reason & Reason.BEACON_LOSS),
                "radar_valid": int(out.mode is not Mode.FAULT),
                "deadline_misses": min(stats.deadline_misses, 65535),
                "rejects": min(sum(state.rejects), 65535),
                "cycle_max": self._take_period_max_us()}

    def _take_period_max_us(self) -> float:
        """The longest cycle since the last status frame, in the frame's 10 us steps."""
        longest, self._period_max_ns = self._period_max_ns, 0
        return min(2550.0, 10.0 * round(longest / 1e4))

    def close(self) -> None:
        """Idempotent: status STOPPING, bus down, sessions closed, recording flushed."""
        if self._closed:
            return
        self._closed = True
        try:
            self.can.send_status({"state": STATE_STOPPING, "deadline_miss": 0,
                                  "model_loaded": 1, "beacons_fresh": 0, "radar_valid": 0,
                                  "deadline_misses": min(self.stats.deadline_misses, 65535),
                                  "rejects": min(sum(self.state.rejects), 65535),
                                  "cycle_max": 0})
        except Exception as err:  # closing goes on whatever the bus says
            log.warning("could not send the STOPPING status: %s", err)
        try:
            if self.recorder is not None:
                self.recorder.flush()
        finally:
            try:
                self.bus.shutdown()
            finally:
                self.v2v.close()
