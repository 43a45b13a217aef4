"""The platoon world in real time around real daemon processes.

Every 10 ms of wall-clock time (absolute deadlines on the monotonic clock; a late step is
caught up at once, so world time stays wall time): the harness drains the beacons each
follower *received* from the radio medium and the mode frames each defended follower's
daemon wrote on its own CAN bus; every follower's controller obeys its mode (CACC on the
received beacons, ACC on its radar) exactly as in the virtual-time world (same controller
code, same seeded radar noise and traffic); the harness writes each defended follower's
radar and ego frames onto that follower's bus and transmits every vehicle's beacon into the
medium. A defended vehicle whose daemon goes silent for ``heartbeat_timeout_s`` (or says it
is stopping) reverts to ACC by itself.

Before the scenario clock starts, the platoon stands still and beacons until every daemon
commands CACC (they need a second or two to start and fill their filters).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from onboard.core.messages import Beacon, Mode, Reason
from onboard.runtime.beacon_wire import BeaconFormatError, decode_beacon, encode_beacon
from onboard.runtime.can_codec import (
    EGO_ID,
    MODE_ID,
    RADAR_ID,
    RADAR_STATUS_OK,
    STATUS_ID,
    CanCodec,
    FrameError,
)
from onboard.runtime.timing import LatencyHistogram
from sim_harness.controllers import speed_tracking_accel
from sim_harness.dynamics import advance, clamp_command, engine_alpha
from sim_harness.live.radio import RadioMedium, listens_to, rx_key
from sim_harness.world import (
    LEADER_ID,
    WorldConfig,
    disturbances,
    follower_command,
    initial_positions,
)

log = logging.getLogger(__name__)

STATE_STOPPING = 3  # GUARD_STATUS.state
_NO_BEACON = Beacon(0, 0, 0.0, 0.0, 0.0, 0.0)  # ACC reads no beacon
GENUINE_KEPT = 256  # transmitted beacons remembered per vehicle, to judge deliveries
DELIVERIES_KEPT = 60_000  # per link: the last 10 minutes at 100 Hz, bounded for long runs


class LiveError(RuntimeError):
    """A live run cannot start or go on (a daemon never came up, a bus cannot open)."""


@dataclass(frozen=True, slots=True)
class LiveConfig:
    world: WorldConfig
    seed: int = 0
    defended: tuple[int, ...] = (3,)  # followers whose daemons the harness expects
    target: int = 3  # whose gap and mode the result reports (the attacked receiver)
    platoon: int = 1
    # 30 mode frames: longer than the host stalls of a shared VM (see RIG_VALIDITY)
    heartbeat_timeout_s: float = 0.3
    startup_timeout_s: float = 60.0
    settle_s: float = 0.5  # every daemon in CACC this long before the clock starts

    def __post_init__(self) -> None:
        n = self.world.n_vehicles
        if not self.defended or any(not 2 <= v <= n for v in self.defended):
            raise ValueError(f"defended vehicles must be followers 2..{n}, got {self.defended}")
        if not 2 <= self.target <= n:
            raise ValueError(f"target must be a follower 2..{n}, got {self.target}")
        if self.heartbeat_timeout_s <= 0:
            raise ValueError("heartbeat_timeout_s must be > 0")


@dataclass
class LinkStats:
    """What the medium delivered on one link, judged against what was transmitted."""

    genuine: int = 0
    falsified: int = 0  # not byte-equal to the beacon transmitted with that sequence number
    stale: int = 0  # a genuine beacon older than the newest one delivered (a replay)
    unauthentic: int = 0  # malformed, or a tag that does not verify (with beacon keys)
    first_falsified_s: float | None = None  # scenario time
    # (scenario time, genuine?) of the newest DELIVERIES_KEPT deliveries, for the
    # attach/detach checks; the counts above cover the whole run
    deliveries: deque[tuple[float, bool]] = field(
        default_factory=lambda: deque(maxlen=DELIVERIES_KEPT))


@dataclass
class VehicleLink:
    """The harness's side of one defended follower: its bus, codec and heartbeat."""

    vehicle_id: int
    bus: Any
    mode: Mode = Mode.ACC  # until the daemon says otherwise
    reason: int = 0
    last_frame_mono: float | None = None
    stopping: bool = False
    heartbeat_lost: bool = True
    frames: int = 0
    rejected: int = 0
    counter: int = 0
    # (scenario time lost, scenario time back or None)
    heartbeat_gaps: list[list[float | None]] = field(default_factory=list)


@dataclass
class LiveResult:
    collided: bool
    collision_time_s: float | None
    end_time_s: float
    min_gap_m: float  # of the target, over the run
    min_gap_any_m: float
    onset_s: float | None  # scenario time of the first falsified beacon the target received
    first_acc_after_onset_s: float | None
    acc_fraction_pre_onset: float
    links: dict[tuple[int, int], LinkStats]
    heartbeat_gaps: dict[int, list[list[float | None]]]
    mode_frames: dict[int, int]
    mode_frames_rejected: dict[int, int]
    late_steps: int  # steps that started more than one period late (caught up)
    max_lag_s: float
    startup_s: float  # from the first beacon to every daemon in CACC
    start_wall_s: float  # time.time() at scenario time 0 (medium events are wall times)
    t_s: np.ndarray  # per step
    gap_m: np.ndarray  # (steps, followers) true gaps
    mode: np.ndarray  # (steps, followers) the mode each follower drove in
    received_offset_mps: np.ndarray  # target's received predecessor speed minus the genuine
    target_reason: np.ndarray  # the Reason bits of the target's last mode command

    def to_dict(self) -> dict[str, Any]:
        return {"collided": self.collided, "collision_time_s": self.collision_time_s,
                "end_time_s": self.end_time_s, "min_gap_m": self.min_gap_m,
                "min_gap_any_m": self.min_gap_any_m, "onset_s": self.onset_s,
                "first_acc_after_onset_s": self.first_acc_after_onset_s,
                "acc_fraction_pre_onset": self.acc_fraction_pre_onset,
                "late_steps": self.late_steps, "max_lag_s": self.max_lag_s,
                "startup_s": self.startup_s,
                "links": {f"{s}:{r}": {"genuine": ls.genuine, "falsified": ls.falsified,
                                       "stale": ls.stale, "unauthentic": ls.unauthentic}
                          for (s, r), ls in self.links.items()},
                "heartbeat_gaps": {str(v): g for v, g in self.heartbeat_gaps.items()},
                "mode_frames": {str(v): n for v, n in self.mode_frames.items()},
                "mode_frames_rejected": {str(v): n
                                         for v, n in self.mode_frames_rejected.items()}}


@dataclass(frozen=True, slots=True)
class StepView:
    """What a ``on_step`` hook sees: scenario time and where the vehicles are."""

    t_s: float
    k: int
    position_m: tuple[float, ...]
    distance_m: tuple[float, ...]  # driven since the start, per vehicle
    modes: tuple[Mode, ...]


class LiveWorld:
    """One live run. ``buses``: vehicle id -> an open python-can bus to its daemon."""

    def __init__(self, cfg: LiveConfig, session: Any, buses: dict[int, Any],
                 beacon_keys: dict[int, bytes] | None = None) -> None:
        """``beacon_keys``: every vehicle signs its beacons, and a simulated vehicle, like
        its daemon, takes only beacons whose tag verifies."""
        import zenoh

        self.cfg = cfg
        missing = set(cfg.defended) - set(buses)
        if missing:
            raise LiveError(f"no CAN bus for defended vehicles {sorted(missing)}")
        self.session = session
        n = cfg.world.n_vehicles
        self.followers = tuple(range(2, n + 1))
        self.medium = RadioMedium(session, cfg.platoon, self.followers, LEADER_ID)
        self._rx = {(s, r): session.declare_subscriber(rx_key(cfg.platoon, r, s),
                                                       zenoh.handlers.RingChannel(64))
                    for r in self.followers for s in listens_to(r, LEADER_ID)}
        self.links = {link: LinkStats() for link in self._rx}
        self.vehicles = {v: VehicleLink(v, buses[v]) for v in cfg.defended}
        self.codec = CanCodec()
        # what each vehicle transmitted, by sequence number, the last GENUINE_KEPT of them
        self._genuine: dict[int, dict[int, bytes]] = {i: {}
                                                              for i in range(1, n + 1)}
        self._newest_seq: dict[tuple[int, int], int] = {}
        self._received: dict[tuple[int, int], Beacon] = {}
        self.beacon_keys = beacon_keys
        # fault injection on the CAN side, set by an on_step hook: vehicle id -> scenario
        # time until which its sensor frames are not sent; vehicle id -> junk frames a step
        self.can_silent_until: dict[int, float] = {}
        self.can_flood_per_step: dict[int, int] = {}
        self._now_t = 0.0
        self.stop = False
        self.step_work = LatencyHistogram()  # the harness's own work per step

    # --- the edges -----------------------------------------------------------------
    def _transmit(self, beacons: list[Beacon]) -> None:
        keys = self.beacon_keys
        for b in beacons:
            payload = encode_beacon(b, None if keys is None else keys[b.sender_id])
            sent = self._genuine[b.sender_id]
            sent[b.seq] = payload
            sent.pop(b.seq - GENUINE_KEPT, None)
            self.medium.transmit(b.sender_id, payload)

    def _drain_beacons(self, t_s: float, counting: bool) -> None:
        for link, sub in self._rx.items():
            stats = self.links[link]
            while (sample := sub.try_recv()) is not None:
                payload = sample.payload.to_bytes()
                try:
                    beacon = decode_beacon(payload, self.beacon_keys)
                except BeaconFormatError:  # malformed or not authentic: not used
                    beacon = None
                    stats.unauthentic += 1
                genuine = (beacon is not None
                           and self._genuine[link[0]].get(beacon.seq) == payload)
                if beacon is not None:
                    self._received[link] = beacon  # the vehicle's CACC reads what came in
                if not counting:
                    continue
                if genuine and beacon.seq < self._newest_seq.get(link, 0):
                    stats.stale += 1
                    genuine = False
                elif genuine:
                    stats.genuine += 1
                    self._newest_seq[link] = beacon.seq
                else:
                    stats.falsified += 1
                    if stats.first_falsified_s is None:
                        stats.first_falsified_s = t_s
                stats.deliveries.append((t_s, genuine))

    def _drain_modes(self, t_s: float, now_mono: float) -> None:
        timeout = self.cfg.heartbeat_timeout_s
        for veh in self.vehicles.values():
            while (msg := veh.bus.recv(timeout=0.0)) is not None:
                if msg.arbitration_id not in (MODE_ID, STATUS_ID):
                    continue  # our own radar and ego frames, where the bus loops them back
                try:
                    decoded = self.codec.decode(msg.arbitration_id, bytes(msg.data))
                except FrameError as err:
                    veh.rejected += 1
                    log.warning("vehicle %d: frame 0x%X rejected: %s", veh.vehicle_id,
                                msg.arbitration_id, err)
                    continue
                veh.last_frame_mono = now_mono
                if decoded.frame_id == STATUS_ID:
                    veh.stopping = decoded.values["state"] == STATE_STOPPING
                    continue
                veh.frames += 1
                veh.stopping = False
                veh.mode = Mode(int(decoded.values["mode"]))
                veh.reason = int(decoded.values["reason"])
            silent = (veh.last_frame_mono is None or veh.stopping
                      or now_mono - veh.last_frame_mono > timeout)
            if silent and not veh.heartbeat_lost:
                veh.heartbeat_gaps.append([t_s, None])
                log.warning("vehicle %d: no mode command for %.0f ms: ACC by itself",
                            veh.vehicle_id, timeout * 1e3)
            elif not silent and veh.heartbeat_lost and veh.heartbeat_gaps:
                veh.heartbeat_gaps[-1][1] = t_s
            veh.heartbeat_lost = silent

    def _send_sensors(self, x: list[float], v: list[float], a: list[float],
                      gaps: list[float], gap_noise: list[float], rel_noise: list[float]) -> None:
        for vid, veh in self.vehicles.items():
            flood = self.can_flood_per_step.get(vid, 0)
            for _ in range(flood):  # an unknown id at full bus load: the daemon must cope
                veh.bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8),
                                         is_extended_id=False))
            if self._now_t < self.can_silent_until.get(vid, -1.0):
                continue
            i = vid - 1
            radar = self.codec.encode(RADAR_ID, {
                "gap": min(max(gaps[i - 1] + gap_noise[i], 0.0), 655.0),
                "rel_speed": v[i - 1] - v[i] + rel_noise[i], "status": RADAR_STATUS_OK},
                veh.counter)
            ego = self.codec.encode(EGO_ID, {"speed": v[i], "accel": a[i]}, veh.counter)
            veh.counter = (veh.counter + 1) % 16
            veh.bus.send(can.Message(arbitration_id=RADAR_ID, data=radar, is_extended_id=False))
            veh.bus.send(can.Message(arbitration_id=EGO_ID, data=ego, is_extended_id=False))

    def mode_of(self, vid: int) -> Mode:
        veh = self.vehicles.get(vid)
        if veh is None:
            return Mode.CACC  # an undefended follower always trusts its beacons
        if veh.heartbeat_lost:
            return Mode.ACC
        return Mode.ACC if veh.mode is Mode.FAULT else veh.mode

    # --- the run -------------------------------------------------------------------
    def run(self, on_step: Callable[[StepView], None] | None = None) -> LiveResult:
        cfg, world = self.cfg, self.cfg.world
        dt = world.dt_s
        n = world.n_vehicles
        period_ns = int(dt * 1e9)
        params = world.vehicle
        alpha = engine_alpha(dt, params.engine_tau_s)
        length = params.length_m
        coefficients = world.cacc.coefficients
        v_ref, a_ref, gap_noise, rel_noise = disturbances(world, cfg.seed)
        n_steps = len(v_ref)
        x = initial_positions(world)
        start_x = list(x)
        v = [0.0] * n
        a = [0.0] * n
        u_prev = [0.0] * n
        seq = 0
        still_noise = np.random.default_rng(cfg.seed + 0x5EED)

        # --- stand still until every daemon commands CACC
        t_begin = time.monotonic()
        in_cacc_since: float | None = None
        k_warm = 0
        while not self.stop:
            now = time.monotonic()
            self._drain_beacons(0.0, counting=False)
            self._drain_modes(0.0, now)
            all_cacc = all(not veh.heartbeat_lost and veh.mode is Mode.CACC
                           for veh in self.vehicles.values())
            if all_cacc:
                in_cacc_since = in_cacc_since or now
                if now - in_cacc_since >= cfg.settle_s:
                    break
            else:
                in_cacc_since = None
            if now - t_begin > cfg.startup_timeout_s:
                states = ", ".join(
                    f"vehicle {veh.vehicle_id}: " + ("silent" if veh.heartbeat_lost else
                                                     f"{veh.mode.name} ({Reason(veh.reason)!r})")
                    for veh in self.vehicles.values())
                raise LiveError(f"the daemons did not all reach CACC within "
                                f"{cfg.startup_timeout_s:.0f} s: {states}")
            gaps = [x[i - 1] - length - x[i] for i in range(1, n)]
            noise_g = (still_noise.standard_normal(n) * world.radar_gap_sd_m).tolist()
            noise_r = (still_noise.standard_normal(n) * world.radar_rel_speed_sd_mps).tolist()
            self._send_sensors(x, v, a, gaps, noise_g, noise_r)
            seq += 1
            wall = time.time()
            self._transmit([Beacon(i + 1, seq, wall, x[i], 0.0, 0.0) for i in range(n)])
            k_warm += 1
            wait = t_begin + k_warm * dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        startup_s = time.monotonic() - t_begin

        # --- the scenario, in real time
        modes = [Mode.CACC] * n
        target_i = cfg.target - 1
        rows_t: list[float] = []
        rows_gap: list[list[float]] = []
        rows_mode: list[list[int]] = []
        rows_offset: list[float] = []
        rows_reason: list[int] = []
        target_link = self.vehicles.get(cfg.target)
        min_gap_target = min_gap_any = float("inf")
        collision_time: float | None = None
        first_acc_after: float | None = None
        acc_pre = steps_pre = 0
        late = 0
        max_lag = 0.0
        start_ns = time.monotonic_ns()
        start_wall = time.time()
        k = 0
        t = 0.0
        while k < n_steps and not self.stop:
            deadline = start_ns + k * period_ns
            lag = time.monotonic_ns() - deadline
            if lag < 0:
                time.sleep(-lag / 1e9)
            elif lag > period_ns:
                late += 1
                max_lag = max(max_lag, lag / 1e9)
            t = k * dt
            step_began = time.perf_counter_ns()
            if x[0] - start_x[0] >= world.distance_m:
                break
            now = time.monotonic()
            self._drain_beacons(t, counting=True)
            self._drain_modes(t, now)
            gaps = [x[i - 1] - length - x[i] for i in range(1, n)]
            onset = self.links[(cfg.target - 1, cfg.target)].first_falsified_s

            u = [0.0] * n
            u[0] = speed_tracking_accel(v[0], v_ref[k], a_ref[k])
            head = 0
            for i in range(1, n):
                vid = i + 1
                mode = self.mode_of(vid)
                pred = self._received.get((vid - 1, vid))
                if head == 0:
                    lead = self._received.get((LEADER_ID, vid))
                else:  # split: the member that left CACC leads those behind it; the
                    # harness stands in for the split manoeuvre's beacon with its state
                    lead = Beacon(head + 1, seq, t, x[head], v[head], u_prev[head])
                if pred is None or lead is None:
                    mode = Mode.ACC  # nothing received yet: radar only
                modes[i] = mode
                radar_gap = gaps[i - 1] + gap_noise[k][i]
                radar_rel = (v[i - 1] - v[i]) + rel_noise[k][i]
                u[i] = follower_command(world, coefficients, mode, v[i], radar_gap, radar_rel,
                                        pred or _NO_BEACON, lead or _NO_BEACON)
                if mode is not Mode.CACC:
                    head = i
            received_pred = self._received.get((cfg.target - 1, cfg.target))
            rows_offset.append(0.0 if received_pred is None
                               else received_pred.speed_mps - v[target_i - 1])

            # --- metrics
            in_acc = modes[target_i] is not Mode.CACC
            if onset is None:
                steps_pre += 1
                acc_pre += in_acc
            elif in_acc and first_acc_after is None:
                first_acc_after = t - onset
            min_gap_target = min(min_gap_target, gaps[target_i - 1])
            min_gap_any = min(min_gap_any, min(gaps))
            rows_t.append(t)
            rows_gap.append(gaps)
            rows_mode.append([int(m) for m in modes[1:]])
            rows_reason.append(0 if target_link is None else target_link.reason)
            if min(gaps) <= 0.0:
                collision_time = t
                break
            if on_step is not None:
                on_step(StepView(t, k, tuple(x),
                                 tuple(xi - si for xi, si in zip(x, start_x, strict=True)),
                                 tuple(modes)))

            # --- out to the daemons: the sensors now, the beacons of this state
            self._now_t = t
            self._send_sensors(x, v, a, gaps, gap_noise[k], rel_noise[k])
            seq += 1
            wall = time.time()
            self._transmit([Beacon(i + 1, seq, wall, x[i], v[i], u_prev[i]) for i in range(n)])

            for i in range(n):
                command = clamp_command(u[i], params)
                u_prev[i] = command
                x[i], v[i], a[i] = advance(x[i], v[i], a[i], command, alpha, dt)
            self.step_work.record(time.perf_counter_ns() - step_began)
            k += 1

        onset = self.links[(cfg.target - 1, cfg.target)].first_falsified_s
        return LiveResult(
            collided=collision_time is not None, collision_time_s=collision_time,
            end_time_s=t, min_gap_m=max(min_gap_target, 0.0),
            min_gap_any_m=max(min_gap_any, 0.0), onset_s=onset,
            first_acc_after_onset_s=first_acc_after,
            acc_fraction_pre_onset=acc_pre / steps_pre if steps_pre else 0.0,
            links=self.links,
            heartbeat_gaps={v: veh.heartbeat_gaps for v, veh in self.vehicles.items()},
            mode_frames={v: veh.frames for v, veh in self.vehicles.items()},
            mode_frames_rejected={v: veh.rejected for v, veh in self.vehicles.items()},
            late_steps=late, max_lag_s=max_lag, startup_s=startup_s, start_wall_s=start_wall,
            t_s=np.asarray(rows_t), gap_m=np.asarray(rows_gap).reshape(-1, n - 1),
            mode=np.asarray(rows_mode, dtype=int).reshape(-1, n - 1),
            received_offset_mps=np.asarray(rows_offset),
            target_reason=np.asarray(rows_reason, dtype=int))

    def close(self) -> None:
        for sub in self._rx.values():
            sub.undeclare()
        self.medium.close()
