"""The V2V beacon on the wire: versioned, fixed-size, little endian (56 bytes).

    u8  version (1)        u8  flags (0; reserved)      u16 sender id
    u32 sequence number    f64 sender timestamp, s (shared clock: GNSS time in a car,
    f64 position, m        f64 speed, m/s                CLOCK_REALTIME in a rig)
    f64 acceleration, m/s^2 (the sender's command)
    16 bytes authentication tag (zeros until beacons are authenticated)

Decoding checks length and version; the cycle core checks the values (finite, in range,
fresh, newer sequence number).
"""

from __future__ import annotations

import struct

from onboard.messages import Beacon

BEACON_VERSION = 1
_WIRE = struct.Struct("<BBHIdddd16s")
BEACON_SIZE = _WIRE.size
NO_TAG = bytes(16)


class BeaconFormatError(ValueError):
    pass


def encode_beacon(beacon: Beacon, tag: bytes = NO_TAG) -> bytes:
    if not 0 <= beacon.sender_id <= 0xFFFF or not 0 <= beacon.seq <= 0xFFFFFFFF:
        raise BeaconFormatError(f"sender id {beacon.sender_id} or sequence {beacon.seq} "
                                "does not fit the wire format")
    return _WIRE.pack(BEACON_VERSION, 0, beacon.sender_id, beacon.seq, beacon.sent_s,
                      beacon.position_m, beacon.speed_mps, beacon.accel_mps2, tag)


def decode_beacon(payload: bytes) -> Beacon:
    if len(payload) != BEACON_SIZE:
        raise BeaconFormatError(f"beacon of {len(payload)} bytes, expected {BEACON_SIZE}")
    version, _flags, sender, seq, sent, pos, speed, accel, _tag = _WIRE.unpack(payload)
    if version != BEACON_VERSION:
        raise BeaconFormatError(f"beacon version {version}, expected {BEACON_VERSION}")
    return Beacon(sender, seq, sent, pos, speed, accel)
