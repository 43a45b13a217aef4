"""The data the cycle core consumes and produces. Immutable, typed, cheap to build."""

from __future__ import annotations

from enum import IntEnum, IntFlag
from typing import NamedTuple


class Mode(IntEnum):
    CACC = 0
    ACC = 1
    FAULT = 2  # an input the controller needs is invalid: the vehicle falls back to ACC
    DCACC = 3  # degraded CACC (radar only, a longer time gap): the fallback where chosen


class Beacon(NamedTuple):
    """One V2V beacon as received (the attacker may have falsified any field)."""

    sender_id: int
    seq: int
    sent_s: float  # sender's timestamp
    position_m: float
    speed_mps: float
    accel_mps2: float  # the sender's commanded acceleration (as Plexe and SUMO send)
    # the sender's own accuracy, a 95 % confidence as CAMs and VeReMi logs carry it (0: not
    # reported); the receiver's checks may judge the fields by them
    position_conf_m: float = 0.0
    speed_conf_mps: float = 0.0
    accel_conf_mps2: float = 0.0
    heading_conf_deg: float = 0.0
    # what the sender drives (its guard's mode as its controller obeys it, or ACC for a
    # loss of its own beacons), and whether it follows someone other than the platoon's
    # leader (it drives out of CACC, or its predecessor's beacon said detached): what a
    # platooning message says of a member's role, so that those behind learn of a split
    mode: Mode = Mode.CACC
    detached: bool = False


def leads_split(pred: Beacon) -> bool:
    """Whether a follower takes its predecessor as its leader: the predecessor's beacon
    says it drives out of CACC or is itself behind such a member, so the platoon's
    leader no longer leads the string the follower is in (what CACC's leader terms, and
    the guard's view of the leader, then follow)."""
    return bool(pred.mode or pred.detached)


class RadarSample(NamedTuple):
    gap_m: float
    rel_speed_mps: float  # predecessor speed minus ego speed
    sensor_ok: bool  # the radar's own status bit
    t_s: float


class EgoSample(NamedTuple):
    speed_mps: float
    accel_mps2: float
    t_s: float
    # along the route, in the beacons' coordinate (EGO_POSITION); None where the vehicle
    # has no such frame: the checks of the claimed gap then do not judge
    position_m: float | None = None


class CycleInputs(NamedTuple):
    now_s: float
    beacons: tuple[Beacon, ...]  # everything received since the last cycle
    radar: RadarSample | None  # the newest radar sample, if one arrived
    ego: EgoSample | None
    # What the I/O edges refused since the last cycle (malformed beacons and frames), so the
    # core counts every reject in one place and a replay counts them again.
    edge_rejects: tuple[Reject, ...] = ()


class Reason(IntFlag):
    NONE = 0
    POLICY = 1  # the decision policy chose ACC
    DWELL = 2  # ACC held by the minimum dwell time
    BEACON_LOSS = 4  # no fresh beacon from predecessor or leader
    RADAR_INVALID = 8  # radar stale, out of range or reporting a fault
    EGO_INVALID = 16
    OUTPUT_GUARD = 32  # an output was not finite and was replaced before the bus
    RETURN_HOLD = 64  # back to CACC only once the link and the guard have been healthy
    # for the return hold time (policy.return_hold_s)


class Reject(IntEnum):
    """Why an input was refused; each has its own counter."""

    BEACON_UNKNOWN_SENDER = 0
    BEACON_NOT_FINITE = 1
    BEACON_OUT_OF_RANGE = 2
    BEACON_REPLAYED = 3  # sequence number not newer than the fresh link's last one
    BEACON_STALE = 4  # timestamp too old
    BEACON_FROM_FUTURE = 5
    RADAR_NOT_FINITE = 6
    RADAR_OUT_OF_RANGE = 7
    RADAR_SENSOR_FAULT = 8
    EGO_NOT_FINITE = 9
    EGO_OUT_OF_RANGE = 10
    BEACON_MALFORMED = 11  # wrong length or version on the wire
    CAN_UNKNOWN_ID = 12
    CAN_BAD_LENGTH = 13
    CAN_BAD_CHECKSUM = 14
    CAN_COUNTER_JUMP = 15
    CAN_OUT_OF_RANGE = 16
    BEACON_UNAUTHENTICATED = 17  # no tag, an unknown sender's, or a tag that does not verify
    CAN_FOREIGN_OWN_ID = 18  # one of the daemon's own frame ids, sent by another node
    # what the bus itself hands up that is no frame: a zenoh bus's payload too short for its
    # encapsulation or inconsistent with it
    CAN_MALFORMED = 19
    CAN_RECEIVE_ERROR = 20  # the bus raised on receive (SocketCAN's errors, python-can's)
    # an extended-id, remote or error frame: the DBC's frames are standard data frames
    CAN_NOT_DATA_FRAME = 21
    BEACON_WRONG_KEY = 22  # a beacon claiming a sender other than its key expression's
    BEACON_SEQ_JUMP = 23  # a sequence number further ahead of the link's than it can count
    # SecOC-style authenticated frames ([can] secoc_keys): a secured frame whose MAC is
    # missing or does not verify, or a MAC frame without its frame
    CAN_UNAUTHENTICATED = 24
    CAN_REPLAYED = 25  # its freshness value not newer than the stream's last
    CAN_STALE = 26  # its freshness value older than the allowed age, or ahead of the skew


N_REJECT_REASONS = len(Reject)
