"""The onboard daemon: every 10 ms, V2V and CAN in, the cycle core, the mode command out.

The loop is wiring: ``RateKeeper.wait`` (the deadline) -> ``Cycle.tick`` (drain, step,
guard, send, record) -> ``RateKeeper.done`` (was it late) -> monitor. Deadlines are absolute
on the monotonic clock, so the loop never drifts; a cycle that ends after the next deadline
is a counted miss, flagged in the next status frame.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from onboard.core.config import DetectorRates
from onboard.core.cycle import CycleOutputs, CycleState
from onboard.runtime.can_codec import CanCodec
from onboard.runtime.can_edge import CanEdge, open_bus, open_can_log
from onboard.runtime.credentials import RevocationWatch, load_credentials
from onboard.runtime.daemon_config import AuthScheme, DaemonConfig
from onboard.runtime.exclusive import NetworkClaim, SignedClaims, claim_on_this_machine
from onboard.runtime.misbehaviour import Reporter, report_key
from onboard.runtime.monitor import Monitor
from onboard.runtime.pki import TrustStore
from onboard.runtime.realtime import Realtime, apply_realtime
from onboard.runtime.recorder import Recorder
from onboard.runtime.scheduler import Clock, MonotonicClock, RateKeeper
from onboard.runtime.scorers import open_scorer
from onboard.runtime.secoc import SecOc, load_secoc_keys
from onboard.runtime.tick import BusEdges, Cycle, LoopStats
from onboard.runtime.v2v_edge import V2VEdge
from onboard.viz.recording import McapRecorder, Recorders

log = logging.getLogger(__name__)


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


def _network(cfg: DaemonConfig) -> str:
    """What makes two daemons of one vehicle the same one: the bus they write on (a
    SocketCAN interface is the machine's; a zenoh bus its endpoints) and the V2V network."""
    if cfg.can.interface == "zenoh":
        bus = f"zenoh:{cfg.can.channel}:{sorted(map(str, cfg.can.options))}"
    else:
        bus = f"{cfg.can.interface}:{cfg.can.channel}"
    z = cfg.zenoh
    return f"{bus}|{z.mode}|{sorted(z.connect)}|{sorted(z.listen)}"


def run_loop(cycle: Cycle, keeper: RateKeeper, wall_s: Callable[[], float],
             max_cycles: int | None = None, stop: threading.Event | None = None,
             age_s: Callable[[], float] | None = None,
             monitor: Callable[[CycleState, CycleOutputs, float], None] | None = None) -> None:
    """The loop: on each deadline one tick; a tick that overran is a miss the next status
    frame carries; deadlines that passed meanwhile are skipped (the rate keeper's)."""
    stats = cycle.stats
    while (stop is None or not stop.is_set()) and (max_cycles is None
                                                   or stats.cycles < max_cycles):
        stats.lateness.record(keeper.wait())
        now = wall_s()
        out = cycle.tick(now)
        if monitor is not None:
            monitor(cycle.state, out, now)
        if stats.first_cycle_s is None and age_s is not None:
            stats.first_cycle_s = age_s()
        if keeper.done():
            cycle.missed()
        stats.skipped_deadlines = keeper.skipped


class Daemon:
    def __init__(self, cfg: DaemonConfig) -> None:
        self.cfg = cfg
        # one daemon per vehicle: refused here, before any session or bus (onboard.runtime
        # .exclusive); across machines the network claim below watches for another
        self._machine_claim = claim_on_this_machine(cfg.platoon_id, cfg.cycle.vehicle_id,
                                                    _network(cfg))
        self.scorer, card = open_scorer(cfg.model, cfg.cycle.window, cfg.chance_rates,
                                        cfg.chance_world)
        self.card = card
        self.cycle_cfg = replace(cfg.cycle, rates=DetectorRates(card.tpr, card.fpr))
        self.codec = CanCodec(cfg.can.dbc or None)
        heard = (self.cycle_cfg.predecessor_id, self.cycle_cfg.leader_id)
        self.credentials = load_credentials(cfg.auth, cfg.platoon_id,
                                            self.cycle_cfg.vehicle_id, heard)
        self.v2v = V2VEdge.over_zenoh(
            cfg.zenoh, cfg.platoon_id, heard,
            receiver_id=self.cycle_cfg.vehicle_id, key_template=cfg.zenoh.beacon_key,
            beacon_keys=self.credentials.verifier)
        try:
            self.claim = NetworkClaim(self.v2v.source.session,  # type: ignore[attr-defined]
                                      cfg.platoon_id, self.cycle_cfg.vehicle_id,
                                      self.credentials.claims)
            self.bus = open_bus(cfg.can)
        except Exception:
            self.v2v.close()
            raise
        try:
            self.can_log = (open_can_log(cfg.recorder.can_log) if cfg.recorder.can_log
                            else None)
        except Exception:
            self.bus.shutdown()
            self.v2v.close()
            raise
        secoc = (SecOc(load_secoc_keys(cfg.can.secoc_keys), self.codec,
                       cfg.can.secoc_max_age_s, cfg.can.secoc_skew_s)
                 if cfg.can.secoc_keys else None)
        self.can = CanEdge(self.bus, self.codec, cfg.can, self.can_log, secoc)
        creds = self.credentials
        self.revocation_watch = (RevocationWatch(creds.revocation, creds.reload,
                                                 self._trust_changed)
                                 if creds.reload is not None and creds.revocation else None)
        self.reporter = self._reporter()
        self.stop = threading.Event()
        t0 = time.time() + cfg.clock.offset_s  # on the cycle's clock (wall_clock)
        # the card's sha256 is the model's: OnnxScorer has checked them against each other
        # (empty for the checks, which have no file)
        header = {"config": cfg.source, "model_path": cfg.model,
                  "model_sha256": card.model_sha256, "t0": t0}
        self.recorder = (Recorder(Path(cfg.recorder.path), header, cfg.recorder.max_cycles)
                         if cfg.recorder.path else None)
        self.mcap_recorder = self._mcap_recorder(header)
        recording = (Recorders(self.recorder, self.mcap_recorder)
                     if self.recorder is not None and self.mcap_recorder is not None
                     else self.recorder or self.mcap_recorder)
        self.cycle = Cycle(self.cycle_cfg, self.scorer, BusEdges(self.v2v, self.can), t0,
                           cfg.status_every, recording, self.codec.states,
                           keep_last=cfg.realtime.warm_us > 0,
                           beacon_auth=self.credentials.status_value)
        self._closed = False
        # fault injection (off unless asked for): a set event makes one cycle this slow
        self.stall_request = threading.Event()
        self.stall_s = 0.0
        self.cycle.inject = self._maybe_stall
        self.realtime = Realtime()

    def _trust_changed(self, trust: TrustStore) -> None:
        """From the revocation watch's thread: one reference each, swapped whole."""
        self.v2v.beacon_keys = trust
        if isinstance(self.credentials.claims, SignedClaims):
            self.credentials.claims.trust = trust

    def _mcap_recorder(self, header: dict[str, object]) -> McapRecorder | None:
        """``[recorder] mcap``: the cycles' topics as MCAP (the viz extra), or None."""
        cfg = self.cfg.recorder
        if not cfg.mcap:
            return None
        return McapRecorder(Path(cfg.mcap), self.cycle_cfg, cfg.max_cycles,
                            {k: v for k, v in header.items() if k != "config"})

    def _reporter(self) -> Reporter:
        """Misbehaviour reports on the daemon's own key, signed as its vehicle."""
        cyc, creds = self.cycle_cfg, self.credentials
        self.v2v.keep_recent(cyc.predecessor_id)
        session = self.v2v.source.session  # type: ignore[attr-defined]
        publisher = session.declare_publisher(report_key(self.cfg.platoon_id, cyc.vehicle_id))
        hmac_key = (creds.verifier.get(cyc.vehicle_id) if creds.scheme == AuthScheme.HMAC
                    and isinstance(creds.verifier, dict) else None)
        recent = self.v2v.recent[cyc.predecessor_id]
        return Reporter(publisher, self.cfg.platoon_id, cyc.vehicle_id, cyc.predecessor_id,
                        self.card.name, lambda: recent, creds.signer, hmac_key)

    @property
    def stats(self) -> LoopStats:
        return self.cycle.stats

    @property
    def state(self) -> CycleState:
        return self.cycle.state

    def _maybe_stall(self) -> None:
        if self.stall_request.is_set():  # an injected slow cycle (run --fault-stall-ms)
            self.stall_request.clear()
            time.sleep(self.stall_s)

    def run(self, max_cycles: int | None = None, clock: Clock | None = None) -> LoopStats:
        rt = self.cfg.realtime
        self.realtime = apply_realtime(rt.sched_fifo_priority, rt.cpu, rt.lock_memory)
        for note in self.realtime.notes:
            log.warning("%s", note)
        gc.collect()
        gc.freeze()  # start-up objects leave the collector's view: no 5 ms full passes
        cycle, stats = self.cycle, self.cycle.stats
        keeper = RateKeeper(round(self.cycle_cfg.period_s * 1e9), clock or MonotonicClock(),
                            lead_ns=int(max(rt.spin_us, rt.warm_us) * 1e3),
                            warm=cycle.warm if rt.warm_us > 0 else None)
        self._say_what_it_does()
        watch = Monitor(time.time(), self.v2v.keys, self.cfg.can.channel)
        claim, every = self.claim, 10

        unauthenticated = self.credentials.scheme == AuthScheme.NONE
        minute = round(60.0 / self.cycle_cfg.period_s)

        report = self.reporter.observe

        def monitor(state: CycleState, out: CycleOutputs, now_s: float) -> None:
            watch(state, out, now_s)
            report(state, out, now_s)
            if state.cycle % every == 0:
                claim.check()  # raises if an older daemon of this vehicle is out there
            if unauthenticated and state.cycle % minute == 1:
                log.warning("beacons are NOT authenticated ([auth] scheme = \"none\"): "
                            "anyone on the network may speak for the predecessor and the "
                            "leader")

        cpu_start = time.process_time()
        run_loop(cycle, keeper, self.wall_clock(), max_cycles, self.stop, process_age_s,
                 monitor)
        stats.cpu_s += time.process_time() - cpu_start
        stats.wall_s += keeper.elapsed_s()
        return stats

    def wall_clock(self) -> Callable[[], float]:
        """The clock the cycle reads: the host's, or with ``[clock]`` the rig's simulated
        ECU clock (an offset and a drift since start)."""
        offset, drift = self.cfg.clock.offset_s, self.cfg.clock.drift_ppm * 1e-6
        if offset == 0.0 and drift == 0.0:
            return time.time
        start = time.time()

        def ecu_clock() -> float:
            now = time.time()
            return now + offset + drift * (now - start)

        return ecu_clock

    def _say_what_it_does(self) -> None:
        cfg, cyc, card, rt = self.cfg, self.cycle_cfg, self.card, self.realtime
        z = cfg.zenoh
        log.info("vehicle %d (predecessor %d, leader %d, platoon %d), every %.0f ms; "
                 "defender %s", cyc.vehicle_id, cyc.predecessor_id, cyc.leader_id,
                 cfg.platoon_id, cyc.period_s * 1e3, cyc.policy.defender.value)
        log.info("model %s (%s, threshold %g; the game's chance node t = %.3f, f = %.4f, "
                 "the %s rates)", cfg.model, card.name, card.threshold, card.tpr, card.fpr,
                 card.chance)
        log.info("V2V: zenoh %s, connect %s, listen %s%s; beacons on %s", z.mode,
                 list(z.connect) or "nothing", list(z.listen) or "nothing",
                 f", config {z.config_file}" if z.config_file else "", ", ".join(self.v2v.keys))
        log.info("auth: %s", self.credentials.summary)
        log.info("CAN: %s channel %s%s, DBC %s; %s", cfg.can.interface, cfg.can.channel,
                 f" {dict(cfg.can.options)}" if cfg.can.options else "",
                 cfg.can.dbc or "shipped",
                 f"frames authenticated (SecOC-style CMAC, keys {cfg.can.secoc_keys})"
                 if cfg.can.secoc_keys else "frames NOT authenticated (CRC and counter only: "
                 "[can] secoc_keys is empty)")
        log.info("realtime: %s, %s, memory %s%s", "SCHED_FIFO" if rt.sched_fifo else
                 "normal scheduler", f"loop on CPU {rt.loop_cpu}" if rt.loop_cpu is not None
                 else "not pinned", "locked" if rt.memory_locked else "not locked",
                 f", warm pass {cfg.realtime.warm_us:g} us" if cfg.realtime.warm_us else "")
        if cfg.clock.offset_s or cfg.clock.drift_ppm:
            log.info("clock: the rig's simulated ECU clock, the host's %+.1f ms, drifting "
                     "%+.2f ppm", cfg.clock.offset_s * 1e3, cfg.clock.drift_ppm)
        if self.recorder is not None:
            log.info("recording the first %d cycles to %s", cfg.recorder.max_cycles,
                     cfg.recorder.path)
        if self.mcap_recorder is not None:
            log.info("recording the first %d cycles' topics to %s (MCAP)",
                     cfg.recorder.max_cycles, cfg.recorder.mcap)
        if self.can_log is not None:
            log.info("logging the CAN bus to %s (can.Logger)", cfg.recorder.can_log)

    def close(self) -> None:
        """Idempotent: status STOPPING, bus down, sessions closed, recording flushed."""
        if self._closed:
            return
        self._closed = True
        if self.revocation_watch is not None:
            self.revocation_watch.close()
        try:
            self.can.send_status(self.cycle.stopping_values())
        except Exception as err:  # closing goes on whatever the bus says
            log.warning("could not send the STOPPING status: %s", err)
        try:
            if self.recorder is not None:
                self.recorder.flush()
            if self.mcap_recorder is not None:
                self.mcap_recorder.flush()
            if self.can_log is not None:
                self.can_log.stop()  # flushes and closes the file
        finally:
            try:
                self.bus.shutdown()
            finally:
                try:
                    self.claim.close()
                finally:
                    self.v2v.close()
                    if self._machine_claim is not None:
                        self._machine_claim.close()
