"""Hostile inputs for the daemon's boundaries, with the reject each one must produce.

``FuzzRig`` is vehicle 3's daemon cycle between fuzzed inputs and its mode frames: the
daemon's own ``Cycle.tick`` over the real ``CanEdge`` on a python-can ``virtual`` bus and
the real ``V2VEdge`` (with beacon authentication) fed by hand, the real cycle core and
ONNX detector; every mode frame it writes is read back off the bus and decoded strictly.
Every cycle it also sends the genuine radar and ego frames and the genuine beacons of
vehicles 1 and 2, so the core really runs (CACC, detector, game) while the bad inputs
arrive beside them.

Each generated input carries the reason the daemon must give for refusing it; the rig
checks, over the run, that the daemon counted exactly those reasons, that the state the
mode frame is built from only ever holds genuine inputs, and that every frame it writes
decodes within the DBC's ranges. Time is the rig's own (10 ms a cycle), so results do not depend on
the host's clock; cycle cost is measured beside it.
"""

from __future__ import annotations

import math
import random
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import can

from onboard.core.config import CycleConfig, DetectorRates
from onboard.core.cycle import CycleState, step
from onboard.core.messages import Beacon, CycleInputs, Reject
from onboard.runtime.beacon_wire import BEACON_SIZE, BEACON_VERSION, FLAGS_RESERVED, encode_beacon
from onboard.runtime.can_codec import CanCodec, frame_checksum
from onboard.runtime.can_edge import CanConfig, CanEdge
from onboard.runtime.resources import model_path
from onboard.runtime.tick import BusEdges, Cycle
from onboard.runtime.v2v_edge import QueuedPayloads, V2VEdge, decode_payloads

SPEED = 25.0
GAP = 2.0
BUDGET_S = 0.010


class Frame(NamedTuple):
    frame_id: int
    data: bytes
    expected: Reject | None  # None: a genuine frame


class Payload(NamedTuple):
    data: bytes
    expected: Reject | None


FRAME_CLASSES = ("random", "wrong_length", "unknown_id", "own_id", "bad_checksum",
                 "bad_counter", "radar_out_of_range", "radar_fault", "ego_out_of_range",
                 "flood")
BEACON_CLASSES = ("random", "truncated", "oversized", "wrong_version", "unsigned", "bad_tag",
                  "wrong_key", "not_finite", "absurd", "duplicate", "reordered", "stale",
                  "future", "unknown_sender")
# classes that replace the cycle's genuine radar or ego frame (checked by the core, which
# sees only the newest frame of a drain, so never while a flood is still queued)
VALUE_CLASSES = ("radar_out_of_range", "radar_fault", "ego_out_of_range")


def classify_payload(data: bytes) -> Payload:
    """Random bytes as a beacon: malformed unless 72 bytes of version 2 with no reserved
    flag set; then, with keys, unauthenticated (a tag that verifies by chance has odds of
    2^-128). (Version 3 is 128 bytes, a length random payloads here do not take.)"""
    if len(data) != BEACON_SIZE or data[0] != BEACON_VERSION or data[1] & FLAGS_RESERVED:
        return Payload(data, Reject.BEACON_MALFORMED)
    return Payload(data, Reject.BEACON_UNAUTHENTICATED)


@dataclass
class FuzzReport:
    cycles: int = 0
    frames: int = 0  # fuzzed, beside the genuine ones
    beacons: int = 0
    expected: Counter[str] = field(default_factory=Counter)
    counted: Counter[str] = field(default_factory=Counter)
    bad_state: list[str] = field(default_factory=list)  # an invalid input reached the state
    bad_frames: list[str] = field(default_factory=list)  # a mode frame outside the DBC
    mode_frames: int = 0  # read back off the bus, each decoded strictly
    cycle_s: list[float] = field(default_factory=list)
    over_budget_input: int = 0  # cycles over 10 ms that stay over when timed again
    over_budget_stall: int = 0  # cycles over 10 ms that were the host, not the input

    @property
    def mismatched(self) -> dict[str, tuple[int, int]]:
        keys = set(self.expected) | set(self.counted)
        return {k: (self.expected[k], self.counted[k]) for k in sorted(keys)
                if self.expected[k] != self.counted[k]}

    def ok(self) -> bool:
        return not (self.mismatched or self.bad_state or self.bad_frames
                    or self.over_budget_input)


class FuzzRig:
    def __init__(self, seed: int, scorer: object | None = None,
                 keys: dict[int, bytes] | None = None) -> None:
        from onboard.runtime.onnx_scorer import OnnxScorer

        self.rng = random.Random(seed)
        channel = f"fuzz-{seed}-{id(self)}"
        self._tx = can.Bus(interface="virtual", channel=channel)
        self._rx = can.Bus(interface="virtual", channel=channel)
        self.codec = CanCodec()
        self.ids = self.codec.ids
        # the SecOC MAC frames: a counter-only daemon reads past them (no reject of theirs)
        self._auth_ids = frozenset(m.frame_id for m in self.codec.db.messages
                                   if m.name.endswith("_AUTH"))
        self.edge = CanEdge(self._rx, self.codec, CanConfig(interface="virtual"))
        self.keys = keys or {v: bytes([v]) * 32 for v in (1, 2, 3, 4)}
        self.payloads = QueuedPayloads()
        self.v2v = V2VEdge(self.payloads, self.keys)
        cfg = CycleConfig()
        self.scorer = scorer if scorer is not None else OnnxScorer(model_path(), cfg.window)
        card = self.scorer.card  # type: ignore[attr-defined]
        self.cfg = CycleConfig(rates=DetectorRates(card.tpr, card.fpr))
        self.t0 = 1_800_000_000.0
        # the daemon's cycle; it keeps each cycle's inputs, as the warm pass needs them
        self.daemon_cycle = Cycle(self.cfg, self.scorer, BusEdges(self.v2v, self.edge),
                                  self.t0, keep_last=True)
        self.k = 0
        self.pending = 0  # frames on the bus the edge has not drained yet (64 a cycle)
        self.genuine_radar: set[tuple[float, float]] = set()
        self.genuine_beacons: dict[tuple[int, int], Beacon] = {}
        self.report = FuzzReport()
        self._last_jump: dict[int, int] = {}  # frame id -> cycle of its last counter jump

    # --- genuine inputs --------------------------------------------------------------
    def _radar_values(self) -> dict[str, float]:
        gap = round(GAP + self.rng.gauss(0, 0.05), 2)
        rel = round(self.rng.gauss(0, 0.05), 2)
        return {"gap": gap, "rel_speed": rel, "status": 0}

    def _beacon(self, sender: int, now: float) -> Beacon:
        pos = 1000.0 + SPEED * self.k * 0.01 + 6.0 * (2 - sender)
        return Beacon(sender, self.k + 1, now - 0.002, pos, SPEED, 0.0)

    # --- hostile inputs --------------------------------------------------------------
    def frames_of(self, kind: str, counter: int) -> list[Frame]:
        """One hostile frame (a flood: many) and its reason; ``counter`` is the cycle's."""
        rng, codec = self.rng, self.codec
        ids = self.ids
        fid = rng.choice((ids.radar, ids.ego))
        good = codec.encode(fid, self._radar_values() if fid == ids.radar
                            else {"speed": SPEED, "accel": 0.0}, counter)
        if kind == "random":  # any id but the authenticators' (tests/unit/test_secoc.py):
            fid = rng.choice([i for i in range(0x800) if i not in self._auth_ids])
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            return [self.classify(fid, data)]
        if kind == "wrong_length":
            n = rng.choice([i for i in range(9) if i != 8])
            return [Frame(fid, good[:n], Reject.CAN_BAD_LENGTH)]
        if kind == "unknown_id":
            other = rng.choice([i for i in range(0x100, 0x140)
                                if i not in (ids.radar, ids.ego, ids.position)
                                and i not in self._auth_ids])
            return [Frame(other, good, Reject.CAN_UNKNOWN_ID)]
        if kind == "own_id":
            return [Frame(rng.choice((ids.mode, ids.status)), good, Reject.CAN_FOREIGN_OWN_ID)]
        if kind == "bad_checksum":
            data = bytearray(good)
            data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            return [Frame(fid, bytes(data), Reject.CAN_BAD_CHECKSUM)]
        if kind == "bad_counter":  # a replay of this cycle's frame: valid, counter stuck
            return [Frame(fid, good, Reject.CAN_COUNTER_JUMP)]
        if kind == "flood":
            n = rng.randrange(64, 400)
            return [Frame(0x7FF, bytes(8), Reject.CAN_UNKNOWN_ID)] * n
        raise ValueError(f"unknown frame class {kind!r}")

    def classify(self, fid: int, data: bytes) -> Frame:
        """Random bytes on a random id: which reject they must get (a checksum that happens
        to be right is made wrong: valid frames are the structured classes' business)."""
        ids = self.ids
        if fid in self._auth_ids:  # a SecOC MAC frame: counter-only, the daemon reads past
            return Frame(fid, data, None)
        if fid in (ids.mode, ids.status):
            return Frame(fid, data, Reject.CAN_FOREIGN_OWN_ID)
        if fid not in (ids.radar, ids.ego, ids.position):
            return Frame(fid, data, Reject.CAN_UNKNOWN_ID)
        if len(data) != 8:
            return Frame(fid, data, Reject.CAN_BAD_LENGTH)
        if data[7] == frame_checksum(fid, data):
            data = data[:7] + bytes([data[7] ^ 0xFF])
        return Frame(fid, data, Reject.CAN_BAD_CHECKSUM)

    def value_frame(self, kind: str, counter: int) -> Frame:
        """Replaces the cycle's genuine radar or ego frame: well-formed, in sequence, with a
        value the core must refuse."""
        codec, rng = self.codec, self.rng
        if kind == "radar_out_of_range":
            values = rng.choice(({"gap": 655.35, "rel_speed": 0.0, "status": 0},
                                 {"gap": 2.0, "rel_speed": -327.68, "status": 0},
                                 {"gap": 2.0, "rel_speed": 327.67, "status": 0}))
            return Frame(self.ids.radar, codec.encode(self.ids.radar, values, counter),
                         Reject.RADAR_OUT_OF_RANGE)
        if kind == "radar_fault":
            values = {"gap": 2.0, "rel_speed": 0.0, "status": rng.choice((1, 2, 3))}
            return Frame(self.ids.radar, codec.encode(self.ids.radar, values, counter),
                         Reject.RADAR_SENSOR_FAULT)
        values = {"speed": rng.choice((70.5, 655.35)), "accel": 0.0}
        return Frame(self.ids.ego, codec.encode(self.ids.ego, values, counter),
                     Reject.EGO_OUT_OF_RANGE)

    def payload_of(self, kind: str, now: float) -> Payload:
        rng, keys = self.rng, self.keys
        seq = self.k + 1  # this cycle's genuine sequence number
        sender = rng.choice((1, 2))
        b = self._beacon(sender, now)
        signed = encode_beacon(b, keys[sender])
        if kind == "random":
            return classify_payload(bytes(rng.randrange(256) for _ in range(
                rng.choice((0, 8, 55, 56, 57, 71, 72, 73, 90)))))
        if kind == "truncated":
            return Payload(signed[:rng.randrange(BEACON_SIZE)], Reject.BEACON_MALFORMED)
        if kind == "oversized":
            return Payload(signed + bytes(rng.randrange(1, 64)), Reject.BEACON_MALFORMED)
        if kind == "wrong_version":
            version = rng.choice((0, BEACON_VERSION - 1, BEACON_VERSION + 1, 255))
            return Payload(bytes([version]) + signed[1:], Reject.BEACON_MALFORMED)
        if kind == "unsigned":
            return Payload(encode_beacon(b), Reject.BEACON_UNAUTHENTICATED)
        if kind == "bad_tag":
            data = bytearray(signed)
            data[rng.randrange(BEACON_SIZE - 16, BEACON_SIZE)] ^= 0x01
            return Payload(bytes(data), Reject.BEACON_UNAUTHENTICATED)
        if kind == "wrong_key":
            return Payload(encode_beacon(b, bytes(32)), Reject.BEACON_UNAUTHENTICATED)
        # the rest carry valid tags (an insider's, or a broken sender's): the core judges
        if kind == "not_finite":
            field_name = rng.choice(("sent_s", "position_m", "speed_mps", "accel_mps2",
                                     "position_conf_m", "heading_conf_deg"))
            bad = b._replace(**{field_name: rng.choice((math.nan, math.inf, -math.inf))},
                             seq=seq + 1)
            return Payload(encode_beacon(bad, keys[sender]), Reject.BEACON_NOT_FINITE)
        if kind == "absurd":
            bad = rng.choice((b._replace(speed_mps=-1.0), b._replace(speed_mps=1e6),
                              b._replace(accel_mps2=50.0), b._replace(position_m=1e12),
                              b._replace(speed_conf_mps=-0.5)))
            return Payload(encode_beacon(bad._replace(seq=seq + 1), keys[sender]),
                           Reject.BEACON_OUT_OF_RANGE)
        if kind == "duplicate":
            return Payload(signed, Reject.BEACON_REPLAYED)
        if kind == "reordered":
            old = b._replace(seq=max(1, seq - rng.randrange(1, 50)))
            return Payload(encode_beacon(old, keys[sender]), Reject.BEACON_REPLAYED)
        if kind == "stale":
            return Payload(encode_beacon(b._replace(seq=seq + 1, sent_s=now - 5.0),
                                         keys[sender]), Reject.BEACON_STALE)
        if kind == "future":
            return Payload(encode_beacon(b._replace(seq=seq + 1, sent_s=now + 5.0),
                                         keys[sender]), Reject.BEACON_FROM_FUTURE)
        if kind == "unknown_sender":
            other = b._replace(sender_id=4)
            return Payload(encode_beacon(other, keys[4]), Reject.BEACON_UNKNOWN_SENDER)
        raise ValueError(f"unknown beacon class {kind!r}")

    # --- one cycle -------------------------------------------------------------------
    def cycle(self, frame_kinds: list[str], beacon_kinds: list[str],
              extra_frames: list[tuple[int, bytes]] = (), extra_payloads: list[bytes] = ()
              ) -> None:
        rep = self.report
        now = self.t0 + self.k * 0.01
        counter = self.k % 16
        frames: list[Frame] = []
        queued_before = self.pending
        values_wanted = [k for k in frame_kinds if k in VALUE_CLASSES]
        replaced_ids: set[int] = set()
        if values_wanted and queued_before == 0:
            f = self.value_frame(values_wanted[0], counter)
            # the core must see it: nothing queued before it, and its stream valid again
            # (two good frames since the last counter jump)
            if self.k - self._last_jump.get(f.frame_id, -1) >= 3:  # a new stream: too
                frames.append(f)
                replaced_ids.add(f.frame_id)
        radar_values = self._radar_values()
        radar_id, ego_id = self.ids.radar, self.ids.ego
        if radar_id not in replaced_ids:
            data = self.codec.encode(radar_id, radar_values, counter)
            sent = self.codec.decode(radar_id, data).values  # as the wire quantises them
            self.genuine_radar.add((sent["gap"], sent["rel_speed"]))
            frames.append(Frame(radar_id, data, None))
        if ego_id not in replaced_ids:
            frames.append(Frame(ego_id, self.codec.encode(ego_id, {"speed": SPEED,
                                                                   "accel": 0.0}, counter),
                                None))
        for kind in frame_kinds:
            if kind not in VALUE_CLASSES:
                new = self.frames_of(kind, counter)
                if kind == "bad_counter":
                    self._last_jump[new[0].frame_id] = self.k
                frames += new
        frames += [self.classify(fid, data) for fid, data in extra_frames]
        for f in frames:
            self._tx.send(can.Message(arbitration_id=f.frame_id, data=f.data,
                                      is_extended_id=False))
            if f.expected is not None:
                rep.expected[f.expected.name] += 1
                rep.frames += 1
        self.pending += len(frames)

        payloads: list[Payload] = []
        for sender in (1, 2):
            b = self._beacon(sender, now)
            self.genuine_beacons[(sender, b.seq)] = b
            payloads.append(Payload(encode_beacon(b, self.keys[sender]), None))
        payloads += [self.payload_of(kind, now) for kind in beacon_kinds]
        payloads += [classify_payload(data) for data in extra_payloads]
        for p in payloads:
            if p.expected is not None:
                rep.expected[p.expected.name] += 1
                rep.beacons += 1

        wire = [p.data for p in payloads]
        for data in wire:
            self.payloads.put(data)
        t_start = time.perf_counter()
        self.daemon_cycle.warm()  # the daemon's warm pass (warm_us): it must count nothing
        self.daemon_cycle.tick(now)
        elapsed = time.perf_counter() - t_start
        rep.cycle_s.append(elapsed)
        self._read_back()
        if elapsed > BUDGET_S:
            assert self.daemon_cycle.last is not None
            self._attribute(*self.daemon_cycle.last, wire)
        self.pending = max(0, self.pending - self.edge.cfg.max_frames_per_cycle)
        self._check_state()
        self.k += 1
        rep.cycles += 1

    def _attribute(self, state: CycleState, inputs: CycleInputs, wire: list[bytes]) -> None:
        """Over budget: time the beacon decode and the core again on the same inputs (the
        CAN drain is at most 64 frames); if that is fast now, the host had stalled."""
        best = min(self._time_step(state, inputs, wire) for _ in range(3))
        if best > BUDGET_S:
            self.report.over_budget_input += 1
        else:
            self.report.over_budget_stall += 1

    def _time_step(self, state: CycleState, inputs: CycleInputs, wire: list[bytes]) -> float:
        t = time.perf_counter()
        decode_payloads(wire, self.keys)
        step(state, inputs, self.cfg, self.scorer)  # type: ignore[arg-type]
        return time.perf_counter() - t

    def _read_back(self) -> None:
        """Every frame the cycle wrote, off the bus: each must decode strictly in the DBC."""
        while (msg := self._tx.recv(timeout=0.0)) is not None:
            try:
                self.codec.decode(msg.arbitration_id, bytes(msg.data))
                self.codec.strict_decode(msg.arbitration_id, bytes(msg.data))
            except Exception as err:
                self.report.bad_frames.append(f"cycle {self.k}: 0x{msg.arbitration_id:X} "
                                              f"{bytes(msg.data).hex()}: {err}")
            else:
                if msg.arbitration_id == self.ids.mode:
                    self.report.mode_frames += 1

    @property
    def state(self) -> CycleState:
        return self.daemon_cycle.state

    def _check_state(self) -> None:
        s, rep = self.state, self.report
        if s.radar is not None and (s.radar.gap_m, s.radar.rel_speed_mps) not in \
                self.genuine_radar:
            rep.bad_state.append(f"cycle {self.k}: radar {s.radar} was not sent genuine")
        if s.ego is not None and s.ego.speed_mps != SPEED:
            rep.bad_state.append(f"cycle {self.k}: ego {s.ego} was not sent genuine")
        for b in (s.pred, s.leader):
            if b is not None and self.genuine_beacons.get((b.sender_id, b.seq)) != b:
                rep.bad_state.append(f"cycle {self.k}: beacon {b} was not sent genuine")

    def finish(self) -> FuzzReport:
        """Drain what is still queued (quiet cycles), then count the rejects by reason."""
        while self.pending:
            self.cycle([], [])
        self.report.counted = Counter({Reject(i).name: n
                                       for i, n in enumerate(self.state.rejects) if n})
        return self.report

    def close(self) -> None:
        self._tx.shutdown()
        self._rx.shutdown()


def run_fuzz(seed: int, frames: int, beacons: int, per_cycle: int = 20,
             progress: Callable[[FuzzReport], None] | None = None) -> FuzzReport:
    """The long-run mode: about ``frames`` hostile frames and ``beacons`` hostile beacons,
    ``per_cycle`` of each a cycle, every class, seeded."""
    rig = FuzzRig(seed)
    rng = rig.rng
    try:
        while rig.report.frames < frames or rig.report.beacons < beacons:
            fk = [rng.choice(FRAME_CLASSES) for _ in range(per_cycle)
                  ] if rig.report.frames < frames else []
            if rng.random() > 0.02:
                fk = [k for k in fk if k != "flood"]  # a flood every ~50 cycles
            bk = [rng.choice(BEACON_CLASSES) for _ in range(per_cycle)
                  ] if rig.report.beacons < beacons else []
            rig.cycle(fk, bk)
            if progress is not None and rig.report.cycles % 5000 == 0:
                progress(rig.report)
        return rig.finish()
    finally:
        rig.close()
