"""The platoon world in real time around real daemon processes.

The same platoon model and loop as virtual time (:mod:`sim_harness.model.platoon`), driven by
the wall clock (absolute 10 ms deadlines on the monotonic clock; a late step is caught up
at once, so world time stays wall time), a :class:`RadioLink` (every beacon into the
simulated radio medium over zenoh, what each follower *received* drained from it) and
:class:`DaemonModes` (each defended follower's radar and ego frames onto its own CAN bus,
the mode frames its daemon writes read back). A defended vehicle whose daemon goes silent
for ``heartbeat_timeout_s`` (or says it is stopping) reverts to ACC by itself.

Before the scenario clock starts, the platoon stands still and beacons until every daemon
commands CACC (they need a second or two to start and fill their filters).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from onboard.core.messages import Beacon, Mode, Reason
from onboard.runtime.beacon_wire import (
    BeaconFormatError,
    Verifier,
    decode_beacon,
    encode_beacon,
)
from onboard.runtime.can_codec import EGO, POSITION, RADAR, CanCodec, FrameError
from onboard.runtime.ratelog import RateLimitedLog
from onboard.runtime.secoc import SecOc
from sim_harness.live.radio import RadioMedium, link_name, listens_to, rx_key
from sim_harness.model.channel import Air, ChannelConfig, Fate, InFlight
from sim_harness.model.platoon import (
    LEADER_ID,
    Link,
    ModeSource,
    Platoon,
    StepClock,
    StepView,
    WorldConfig,
    both_records,
    drive,
    v2v_links,
)
from sim_harness.model.result import LivePart, RunResult, result_of, step_recorder

__all__ = ["DaemonModes", "LinkStats", "LiveConfig", "LiveError", "LiveWorld",
           "RadioLink", "StepView", "WallClock"]

log = logging.getLogger(__name__)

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


# ------------------------------------------------------------------------- the channel


@dataclass
class LinkStats:
    """What the medium delivered on one link, judged against what was transmitted."""

    genuine: int = 0
    falsified: int = 0  # not byte-equal to the beacon transmitted with that sequence number
    stale: int = 0  # a genuine beacon older than the newest one delivered (a replay)
    unauthentic: int = 0  # malformed, or a tag that does not verify (with beacon keys)
    sent: int = 0  # beacons its sender transmitted while the run counted
    first_falsified_s: float | None = None  # scenario time
    # (scenario time, genuine?) of the newest DELIVERIES_KEPT deliveries, for the
    # attach/detach checks; the counts above cover the whole run
    deliveries: deque[tuple[float, bool]] = field(
        default_factory=lambda: deque(maxlen=DELIVERIES_KEPT))


def link_counts(stats: LinkStats) -> dict[str, int]:
    """What a link carried: genuine, falsified, stale (replayed), unauthentic, and how many of
    its sender's beacons never arrived (lost, suppressed, or still in flight at the end)."""
    delivered = stats.genuine + stats.falsified + stats.stale + stats.unauthentic
    return {"genuine": stats.genuine, "falsified": stats.falsified, "stale": stats.stale,
            "unauthentic": stats.unauthentic, "sent": stats.sent,
            "not_delivered": max(0, stats.sent - delivered)}


@dataclass(frozen=True)
class RigKeys:
    """How a rig's vehicles authenticate their beacons: what each signs with (its HMAC key
    or its :class:`onboard.runtime.pki.Signer`) and what a receiver verifies with (the key
    file's keys, or the platoon's trust store)."""

    signers: Mapping[int, Any]
    verifier: Verifier


class RadioLink:
    """The live V2V channel: beacons into the radio medium (:mod:`sim_harness.live.radio`),
    each follower's deliveries drained from its own keys and judged against what was sent;
    each simulated vehicle's CACC reads the newest beacon it *received*, as its daemon does.
    Which beacons each sender puts on air and which of them reach whom, when, is the run's
    channel (:class:`sim_harness.model.channel.Air`, seeded as in the virtual world); while the
    platoon stands still before the clock starts, the medium relays every beacon.

    ``beacon_keys``: every vehicle signs its beacons, and a simulated vehicle, like its
    daemon, takes only beacons whose tag verifies."""

    def __init__(self, session: Any, platoon_id: int, n_vehicles: int, target: int,
                 beacon_keys: RigKeys | dict[int, bytes] | None = None,
                 channel: ChannelConfig | None = None, seed: int = 0, dt_s: float = 0.01
                 ) -> None:
        import zenoh

        followers = tuple(range(2, n_vehicles + 1))
        self.air = Air(channel or ChannelConfig(), seed, v2v_links(n_vehicles), dt_s)
        self.in_flight = InFlight()
        self.fates: list[Fate] = []  # with record_fates: every beacon's fate on every link
        self.record_fates = False
        self.medium = RadioMedium(session, platoon_id, followers, LEADER_ID)
        self._rx = {(s, r): session.declare_subscriber(rx_key(platoon_id, r, s),
                                                       zenoh.handlers.RingChannel(64))
                    for r in followers for s in listens_to(r, LEADER_ID)}
        self.links = {link: LinkStats() for link in self._rx}
        self._links_of: dict[int, list[LinkStats]] = {}
        for (s, _), stats in self.links.items():
            self._links_of.setdefault(s, []).append(stats)
        self.target_link = (target - 1, target)
        if isinstance(beacon_keys, dict):  # HMAC: each signs and verifies with the same
            beacon_keys = RigKeys(beacon_keys, beacon_keys)
        self.beacon_keys = beacon_keys
        # what each vehicle transmitted, by sequence number, the last GENUINE_KEPT of them
        self._genuine: dict[int, dict[int, bytes]] = {i: {} for i in range(1, n_vehicles + 1)}
        self._newest_seq: dict[tuple[int, int], int] = {}
        self._received: dict[tuple[int, int], Beacon] = {}
        self._new: dict[int, list[Beacon]] = {r: [] for r in followers}
        self.counting = True  # False while the platoon stands still before the clock starts
        self._t_s = 0.0
        # (link, the beacon received, the genuine one of its number or None) for each
        # reception that is not what its sender sent, while counting (a recording's)
        self.on_falsified: Callable[[tuple[int, int], Beacon, Beacon | None], None] | None \
            = None

    def transmit(self, beacons: list[Beacon], platoon: Platoon) -> None:
        keys, medium, air, k = self.beacon_keys, self.medium, self.air, platoon.k
        if self.counting:
            for sender, receiver, payload in self.in_flight.due(k):
                medium.deliver(sender, (receiver,), payload)
        for b in beacons:
            sender = b.sender_id
            number = air.sending(sender, k) if self.counting else 0
            if number is None:
                continue  # not this sender's beacon time
            payload = encode_beacon(b, None if keys is None else keys.signers[sender])
            sent = self._genuine[sender]
            sent[b.seq] = payload
            sent.pop(b.seq - GENUINE_KEPT, None)
            if not self.counting or air.every_step:
                medium.transmit(sender, payload)
            else:
                now = []
                for fate in air.fates(sender, number, k, platoon.x):
                    if self.record_fates:
                        self.fates.append(fate)
                    if not fate.delivered:
                        continue
                    due = air.due_step(fate.arrive_s)
                    if due <= k:
                        now.append(fate.receiver)
                    else:
                        self.in_flight.push(due, sender, fate.receiver, payload)
                medium.transmit(sender, payload, now)
            if self.counting:
                for stats in self._links_of.get(sender, ()):
                    stats.sent += 1
        self._t_s = platoon.t_s
        self._drain()

    def _drain(self) -> None:
        t_s, counting = self._t_s, self.counting
        for received in self._new.values():
            received.clear()
        for link, sub in self._rx.items():
            stats = self.links[link]
            while (sample := sub.try_recv()) is not None:
                payload = sample.payload.to_bytes()
                try:
                    beacon = decode_beacon(payload)
                    # what its sender signed, byte for byte, needs no verifying again (a
                    # signature costs 100 us); anything else is checked as a daemon would
                    sent = self._genuine[link[0]].get(beacon.seq)
                    genuine = sent == payload
                    if not genuine and self.beacon_keys is not None:
                        beacon = decode_beacon(payload, self.beacon_keys.verifier)
                        # an insider's relay of the sender's beacon, signed again: ECDSA's
                        # signatures differ each time, the beacon is the sender's own
                        genuine = sent is not None and decode_beacon(sent) == beacon
                except BeaconFormatError:  # malformed or not authentic: not used
                    beacon = None
                    genuine = False
                    stats.unauthentic += 1
                if beacon is not None:
                    self._received[link] = beacon  # the vehicle's CACC reads what came in
                    self._new[link[1]].append(beacon)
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
                    if self.on_falsified is not None and beacon is not None:
                        sent = self._genuine[link[0]].get(beacon.seq)
                        self.on_falsified(link, beacon,
                                          None if sent is None else decode_beacon(sent))
                stats.deliveries.append((t_s, genuine))

    def sent_beacon(self, sender: int, seq: int) -> Beacon | None:
        """The beacon ``sender`` transmitted with this sequence number, as its receivers
        decode it (None: not one of its last GENUINE_KEPT): a recording's truth of what a
        daemon received."""
        payload = self._genuine.get(sender, {}).get(seq)
        return None if payload is None else decode_beacon(payload)

    def received(self, vehicle_id: int) -> tuple[Beacon | None, Beacon | None]:
        rx = self._received
        return rx.get((vehicle_id - 1, vehicle_id)), rx.get((LEADER_ID, vehicle_id))

    def delivered(self, vehicle_id: int) -> list[Beacon]:
        """The beacons that reached ``vehicle_id`` this step."""
        return self._new[vehicle_id]

    def truth_offset_mps(self, vehicle_id: int) -> float:
        """How far the newest beacon ``vehicle_id`` holds from its predecessor is from the one
        its predecessor sent with that sequence number (0: genuine, or no longer known)."""
        pred = self._received.get((vehicle_id - 1, vehicle_id))
        if pred is None:
            return 0.0
        sent = self._genuine[vehicle_id - 1].get(pred.seq)
        if sent is None:
            return 0.0
        return pred.speed_mps - decode_beacon(sent).speed_mps  # its own: not verified

    def onset_s(self) -> float | None:
        return self.links[self.target_link].first_falsified_s

    def attacker_p(self) -> float:
        return 0.0  # an injector is a process of its own

    def close(self) -> None:
        for sub in self._rx.values():
            sub.undeclare()
        self.medium.close()


# ----------------------------------------------------------------------- the daemons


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
    counter: int = 0  # EGO_STATE's and EGO_POSITION's, every step
    radar_counter: int = 0  # RADAR_TRACK's, per track (a tracker puts out fewer)
    p_acc: float = 0.0  # from the newest GUARD_MODE
    deadline_misses: int = 0  # from the newest GUARD_STATUS
    cycle_max_us: float = 0.0  # the longest cycle of the status frame's last 100 ms
    # (scenario time lost, scenario time back or None)
    heartbeat_gaps: list[list[float | None]] = field(default_factory=list)
    secoc: Any = None  # its bus's authenticated frames (onboard.runtime.secoc), or None


# how old an authenticated frame may be when the rig reads it: the rig's input time-out
RIG_SECOC_MAX_AGE_S = 0.3


class DaemonModes:
    """Each defended follower's mode from its daemon: radar and ego frames out onto its bus
    every step, its GUARD_MODE frames read back; undefended followers drive CACC."""

    def __init__(self, buses: dict[int, Any], n_vehicles: int, heartbeat_timeout_s: float,
                 secoc_keys: dict[str, bytes] | None = None) -> None:
        """``secoc_keys``: the vehicle's CAN keys: its sensors' frames go out with their MAC
        frames, and it obeys only mode frames whose MAC frame verifies."""
        self.codec = CanCodec()
        self._log = RateLimitedLog(log)
        self.vehicles = {v: VehicleLink(v, bus, secoc=None if secoc_keys is None else SecOc(
            secoc_keys, self.codec, RIG_SECOC_MAX_AGE_S)) for v, bus in sorted(buses.items())}
        self.ids = self.codec.ids
        self._stopping = self.codec.states["STOPPING"]
        self._radar_ok = self.codec.radar_ok
        self._no_target = self.codec.choice(RADAR, "status", "NOT_AVAILABLE")
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._modes = [Mode.CACC] * n_vehicles
        # fault injection on the CAN side, set by an on_step hook: vehicle id -> scenario
        # time until which its sensor frames are not sent; vehicle id -> junk frames a step
        self.can_silent_until: dict[int, float] = {}
        self.can_flood_per_step: dict[int, int] = {}
        # (vehicle id, the GUARD_MODE frame's bytes) for each mode frame taken (a recording's)
        self.on_mode_frame: Callable[[int, bytes], None] | None = None

    def modes(self, platoon: Platoon, link: Link) -> list[Mode]:
        self.drain(platoon.t_s, time.monotonic())
        self.send_sensors(platoon, None)
        modes = self._modes
        for vid in self.vehicles:
            modes[vid - 1] = self.mode_of(vid)
        return modes

    def reported(self) -> bool:
        return False  # the mode frame carries the score, not the report

    def reason(self, vehicle_id: int) -> int:
        veh = self.vehicles.get(vehicle_id)
        return 0 if veh is None or veh.heartbeat_lost else veh.reason

    def outputs_of(self, vehicle_id: int) -> None:
        return None  # a daemon's outputs are its frames

    def detection_counts(self) -> dict[str, int]:
        return {}  # the harness does not know which beacons an injector falsified

    def rejects(self) -> dict[str, int]:
        return {}  # the daemon's own (its stats JSON)

    def mode_of(self, vid: int) -> Mode:
        veh = self.vehicles.get(vid)
        if veh is None:
            return Mode.CACC  # an undefended follower always trusts its beacons
        if veh.heartbeat_lost:
            return Mode.ACC
        return Mode.ACC if veh.mode is Mode.FAULT else veh.mode

    def all_cacc(self) -> bool:
        return all(not veh.heartbeat_lost and veh.mode is Mode.CACC
                   for veh in self.vehicles.values())

    def describe(self) -> str:
        return ", ".join(f"vehicle {veh.vehicle_id}: " + (
            "silent" if veh.heartbeat_lost else f"{veh.mode.name} ({Reason(veh.reason)!r})")
            for veh in self.vehicles.values())

    def drain(self, t_s: float, now_mono: float) -> None:
        timeout = self.heartbeat_timeout_s
        for veh in self.vehicles.values():
            secoc = veh.secoc
            if secoc is not None:
                veh.rejected += len(secoc.expire())  # mode frames whose MAC never came
            while (msg := veh.bus.recv(timeout=0.0)) is not None:
                frame_id, data = msg.arbitration_id, bytes(msg.data)
                if secoc is not None and frame_id in secoc.data_of:  # a MAC frame
                    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                        continue
                    taken = secoc.check(frame_id, data)
                    if isinstance(taken, tuple):
                        frame_id, data = taken
                    else:
                        if secoc.data_of[frame_id] == self.ids.mode:
                            veh.rejected += 1
                            self._log.warning(f"secoc{veh.vehicle_id}", "vehicle %d: mode "
                                              "frame refused: %s", veh.vehicle_id, taken.name)
                        continue
                elif (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                      or frame_id not in (self.ids.mode, self.ids.status)):
                    continue  # our own radar and ego frames, where the bus loops them back
                elif secoc is not None and frame_id == self.ids.mode:
                    if secoc.hold(frame_id, data) is not None:
                        veh.rejected += 1  # the one before came without its MAC frame
                    continue  # obeyed once its MAC frame verifies
                try:
                    decoded = self.codec.decode(frame_id, data)
                except FrameError as err:
                    veh.rejected += 1
                    log.warning("vehicle %d: frame 0x%X rejected: %s", veh.vehicle_id,
                                msg.arbitration_id, err)
                    continue
                veh.last_frame_mono = now_mono
                if decoded.frame_id == self.ids.status:
                    veh.stopping = decoded.values["state"] == self._stopping
                    veh.deadline_misses = int(decoded.values["deadline_misses"])
                    veh.cycle_max_us = float(decoded.values["cycle_max"])
                    continue
                veh.frames += 1
                if self.on_mode_frame is not None:
                    self.on_mode_frame(veh.vehicle_id, data)
                veh.stopping = False
                veh.mode = Mode(int(decoded.values["mode"]))
                veh.reason = int(decoded.values["reason"])
                veh.p_acc = float(decoded.values["p_acc"])
            silent = (veh.last_frame_mono is None or veh.stopping
                      or now_mono - veh.last_frame_mono > timeout)
            if silent and not veh.heartbeat_lost:
                veh.heartbeat_gaps.append([t_s, None])
                log.warning("vehicle %d: no mode command for %.0f ms: ACC by itself",
                            veh.vehicle_id, timeout * 1e3)
            elif not silent and veh.heartbeat_lost and veh.heartbeat_gaps:
                veh.heartbeat_gaps[-1][1] = t_s
            veh.heartbeat_lost = silent

    def send_sensors(self, platoon: Platoon, still_noise: tuple[list[float], list[float]] | None
                     ) -> None:
        """Each defended follower's RADAR_TRACK, EGO_POSITION and EGO_STATE of this step
        (standing still: with ``still_noise``, the radar noise drawn for the wait)."""
        t_s, v = platoon.t_s, platoon.v
        for vid, veh in self.vehicles.items():
            flood = self.can_flood_per_step.get(vid, 0)
            for _ in range(flood):  # an unknown id at full bus load: the daemon must cope
                veh.bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8),
                                         is_extended_id=False))
            if t_s < self.can_silent_until.get(vid, -1.0):
                continue
            i = vid - 1
            if still_noise is None:
                gap, rel = platoon.radar(vid)
            else:
                gap = platoon.gaps[i - 1] + still_noise[0][i]
                rel = v[i - 1] - v[i] + still_noise[1][i]
            # what the vehicle measures (sim_harness.model.sensors): its speed, acceleration
            # and position, and a radar track only when its tracker puts one out
            speed, accel, x = platoon.ego(vid)
            status = self._radar_ok if platoon.radar_sees(vid) else self._no_target
            ego = self.codec.encode(EGO, {"speed": speed, "accel": accel}, veh.counter)
            position = self.codec.encode(POSITION, {"position": x}, veh.counter)
            if still_noise is not None or platoon.radar_fresh(vid):
                radar = self.codec.encode(RADAR, {"gap": min(max(gap, 0.0), 655.0),
                                                  "rel_speed": rel, "status": status},
                                          veh.radar_counter)
                veh.radar_counter = (veh.radar_counter + 1) % 16
                self._send(veh, self.ids.radar, radar)
            veh.counter = (veh.counter + 1) % 16
            self._send(veh, self.ids.position, position)
            self._send(veh, self.ids.ego, ego)

    @staticmethod
    def _send(veh: VehicleLink, frame_id: int, data: bytes) -> None:
        """A sensor frame, and its MAC frame right after it where the bus is secured."""
        veh.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        if veh.secoc is not None:
            auth_id, auth = veh.secoc.protect(frame_id, data)
            veh.bus.send(can.Message(arbitration_id=auth_id, data=auth, is_extended_id=False))


# ------------------------------------------------------------------------ the clock


class WallClock:
    """Step k is due at start + k * dt on the monotonic clock; a step the host made late
    is run at once (world time stays wall time). Beacons carry CLOCK_REALTIME, which the
    daemons judge freshness against."""

    def __init__(self, dt_s: float) -> None:
        self.period_ns = int(dt_s * 1e9)
        self.start_ns: int | None = None
        self.start_wall_s = 0.0
        self.late_steps = 0  # steps that started more than one period late
        self.max_lag_s = 0.0

    def wait(self, k: int) -> None:
        if self.start_ns is None:
            self.start_ns = time.monotonic_ns()
            self.start_wall_s = time.time()
        lag = time.monotonic_ns() - (self.start_ns + k * self.period_ns)
        if lag < 0:
            time.sleep(-lag / 1e9)
        elif lag > self.period_ns:
            self.late_steps += 1
            self.max_lag_s = max(self.max_lag_s, lag / 1e9)

    def stamp(self, t_s: float) -> float:
        return time.time()


# ------------------------------------------------------------------------ the run


def live_summary(result: RunResult) -> dict[str, Any]:
    """A live run's figures as the demo's JSON holds them."""
    live = result.live
    assert live is not None
    return {"collided": result.collided, "collision_time_s": result.collision_time_s,
            "end_time_s": result.end_time_s, "min_gap_m": result.min_gap_m,
            "min_gap_target_m": result.min_gap_target_m,
            "min_gap_by_pair_m": result.min_gap_by_pair_m,
            "mode_switches": result.mode_switches,
            "mode_switches_by_vehicle": result.mode_switches_by_vehicle,
            "onset_s": result.onset_time_s,
            "first_fallback_after_onset_s": result.first_fallback_after_onset_s,
            "fallback_fraction_pre_onset": result.fallback_fraction_pre_onset,
            **result.fallback_fractions,
            "late_steps": live.late_steps, "max_lag_s": live.max_lag_s,
            "startup_s": live.startup_s,
            "links": {link_name(*k): link_counts(ls) for k, ls in live.links.items()},
            "heartbeat_gaps": {str(v): g for v, g in live.heartbeat_gaps.items()},
            "mode_frames": {str(v): n for v, n in live.mode_frames.items()},
            "mode_frames_rejected": {str(v): n for v, n in live.mode_frames_rejected.items()}}


class LiveWorld:
    """One live run: the platoon model driven by a link, a mode source and a clock. By
    default the rig's: the radio medium on ``session``, the daemons on ``buses``, the
    wall clock; a test can hand in others (the in-process link, cores and virtual time)."""

    def __init__(self, cfg: LiveConfig, session: Any = None, buses: dict[int, Any] | None = None,
                 beacon_keys: RigKeys | dict[int, bytes] | None = None,
                 link: Link | None = None, secoc_keys: dict[str, bytes] | None = None,
                 modes: ModeSource | None = None, clock: StepClock | None = None) -> None:
        self.cfg = cfg
        n = cfg.world.n_vehicles
        if modes is None:
            missing = set(cfg.defended) - set(buses or {})
            if missing:
                raise LiveError(f"no CAN bus for defended vehicles {sorted(missing)}")
            modes = DaemonModes(buses or {}, n, cfg.heartbeat_timeout_s, secoc_keys)
        self.link = link if link is not None else RadioLink(
            session, cfg.platoon, n, cfg.target, beacon_keys, cfg.world.channel, cfg.seed,
            cfg.world.dt_s)
        self.modes = modes
        self.clock = clock if clock is not None else WallClock(cfg.world.dt_s)
        self.platoon = Platoon(cfg.world, cfg.seed, cfg.target)
        self.platoon.estimate_pred_accel = True  # a daemon may say DCACC
        if clock is None:
            # on the wall clock a beacon is as old as the host's stalls make it: the
            # controllers' own time-out is the rig's, as the daemons' is (RIG_VALIDITY);
            # in virtual time it stays the world's, so both worlds drive the same
            self.platoon.cacc_timeout_s = max(self.platoon.cacc_timeout_s,
                                              cfg.heartbeat_timeout_s)
        self.stop = False

    # the rig's parts, for hooks and tests
    @property
    def medium(self) -> RadioMedium:
        return self.link.medium  # type: ignore[attr-defined,no-any-return]

    @property
    def can_silent_until(self) -> dict[int, float]:
        return self.modes.can_silent_until  # type: ignore[attr-defined,no-any-return]

    @property
    def can_flood_per_step(self) -> dict[int, int]:
        return self.modes.can_flood_per_step  # type: ignore[attr-defined,no-any-return]

    def _stand_still(self) -> float:
        """Until every daemon commands CACC for ``settle_s``, the platoon standing still and
        beaconing; how long that took."""
        cfg, platoon, link, modes = self.cfg, self.platoon, self.link, self.modes
        if not isinstance(modes, DaemonModes):
            return 0.0
        if isinstance(link, RadioLink):
            link.counting = False
        noise = np.random.default_rng(cfg.seed + 0x5EED)
        sd_gap, sd_rel = cfg.world.sensors.radar_gap_sd_m, cfg.world.sensors.radar_rel_speed_sd_mps
        t_begin = time.monotonic()
        in_cacc_since: float | None = None
        k = 0
        while not self.stop:
            link.transmit(platoon.beacons(time.time()), platoon)
            now = time.monotonic()
            modes.drain(0.0, now)
            if modes.all_cacc():
                in_cacc_since = in_cacc_since or now
                if now - in_cacc_since >= cfg.settle_s:
                    break
            else:
                in_cacc_since = None
            if now - t_begin > cfg.startup_timeout_s:
                raise LiveError(f"the daemons did not all reach CACC within "
                                f"{cfg.startup_timeout_s:.0f} s: {modes.describe()}")
            modes.send_sensors(platoon, ((noise.standard_normal(platoon.n) * sd_gap).tolist(),
                                         (noise.standard_normal(platoon.n) * sd_rel).tolist()))
            k += 1
            wait = t_begin + k * cfg.world.dt_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        if isinstance(link, RadioLink):
            link.counting = True
        return time.monotonic() - t_begin

    def run(self, on_step: Any = None, observer: Any = None) -> RunResult:
        """The run, from the platoon standing still until every daemon is in CACC to the
        route's end, a collision or ``stop``; the result with its live part. ``observer``
        (a :class:`sim_harness.virtual.world.RunObserver`, here of this world's link and
        modes: a recording) sees every step."""
        startup_s = self._stand_still()
        recorder, record = step_recorder(self.platoon.n, self.cfg.target)
        if observer is not None:
            observer.start(self.platoon, self.link, self.modes)
            record = both_records(record, observer.step)
        outcome = drive(self.platoon, self.link, self.modes, self.clock, record, on_step,
                        stopped=lambda: self.stop)
        onset = self.link.onset_s()
        return result_of(self.platoon, outcome, recorder.finish(onset), onset,
                         self.modes.detection_counts(), self.modes.rejects(),
                         self._live_part(startup_s))

    def _live_part(self, startup_s: float) -> LivePart:
        vehicles = getattr(self.modes, "vehicles", {})
        clock = self.clock
        return LivePart(
            links=getattr(self.link, "links", {}),
            heartbeat_gaps={v: veh.heartbeat_gaps for v, veh in vehicles.items()},
            mode_frames={v: veh.frames for v, veh in vehicles.items()},
            mode_frames_rejected={v: veh.rejected for v, veh in vehicles.items()},
            late_steps=getattr(clock, "late_steps", 0),
            max_lag_s=getattr(clock, "max_lag_s", 0.0), startup_s=startup_s,
            start_wall_s=getattr(clock, "start_wall_s", 0.0))

    def close(self) -> None:
        close = getattr(self.link, "close", None)
        if close is not None:
            close()
