"""The V2V beacon on the wire: versioned, fixed-size, little endian (72 bytes).

    u8  version (2)        u8  flags                          u16 sender id
    u32 sequence number    f64 sender timestamp, s (shared clock: GNSS time in a car,
    f64 position, m        f64 speed, m/s                CLOCK_REALTIME in a rig)
    f64 acceleration, m/s^2 (the sender's command)
    f32 x 4 the sender's confidences (95 %; 0: not reported): position m, speed m/s,
        acceleration m/s^2, heading deg (as a CAM's and a VeReMi log's)
    16 bytes authentication tag: HMAC-SHA256 under the sender's key over bytes 0-55,
       truncated to 16 bytes (flags bit 0 set); zeros when unauthenticated

The flags: bit 0 authenticated; bits 1-2 the mode the sender drives (0 CACC, 1 ACC,
2 FAULT, 3 DCACC); bit 3 detached (it follows someone other than the platoon's leader);
bits 4-7 reserved, 0 (a beacon with any set is refused). A sender of the flags' first
version, which sent 0 in bits 1-7, reads as a member in CACC behind the leader.

Version 3 is the same first 56 bytes (the version byte 3, flags bit 0 set) signed by its
sender as IEEE 1609.2 signs (128 bytes):

    56 bytes as above      8 bytes the signer's certificate, its HashedId8
    64 bytes ECDSA P-256 signature (r || s, big endian) over SHA-256 of
       b"platoon-guard beacon\0" + u16 platoon id (little endian) + bytes 0-63

so the signature covers the platoon (a beacon of platoon 1 does not verify in platoon 2),
the sender, the sequence number, the generation time and every field, and the receiver
verifies with the sender's certificate (:mod:`onboard.runtime.pki`), holding no key that
could sign. Version 2's HMAC tag covers bytes 0-55 only, under a key the verifier could
sign with too: for benches; the shipped configs and rigs use version 3.

Decoding checks length, version and, where keys or certificates are configured, the tag or
signature: a beacon that does not verify never reaches the cycle core. The core checks the
values (finite, in range, fresh, a newer sequence number within its window); since the
tag and the signature cover the sequence number and the timestamp, those checks are the
replay window, and an outsider cannot move either.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Mapping
from typing import TYPE_CHECKING, Union

from onboard.core.messages import Beacon, Mode
from onboard.runtime.secrets import KeyFileError, read_key_table, write_owner_only

if TYPE_CHECKING:
    from onboard.runtime.pki import Signer, TrustStore

BEACON_VERSION = 2  # 1: without the confidences (56 bytes), refused
SIGNED_VERSION = 3
SIGNED_DOMAIN = b"platoon-guard beacon\0"
FLAG_AUTHENTICATED = 0x01
MODE_SHIFT, MODE_MASK = 1, 0x06
FLAG_DETACHED = 0x08
FLAGS_RESERVED = 0xF0
_MODES = tuple(Mode)
_WIRE = struct.Struct("<BBHIddddffff16s")
BEACON_SIZE = _WIRE.size
_BODY = BEACON_SIZE - 16
NO_TAG = bytes(16)
MIN_KEY_BYTES = 16
SIGNER_BYTES, SIGNATURE_BYTES = 8, 64
SIGNED_SIZE = _BODY + SIGNER_BYTES + SIGNATURE_BYTES  # 128
_PLATOON = struct.Struct("<H")
# what a receiver verifies with: the senders' HMAC keys, the members' certificates, or
# nothing (a platoon without authentication)
Verifier = Union[Mapping[int, bytes], "TrustStore", None]


class BeaconFormatError(ValueError):
    pass


class BeaconAuthError(BeaconFormatError):
    """Well-formed, but not from whom it claims: no tag, no key for the sender, a bad tag."""


def beacon_tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:16]


def signed_data(platoon_id: int, head: bytes) -> bytes:
    """What a version 3 beacon's signature covers: the domain, the platoon, bytes 0-63."""
    return SIGNED_DOMAIN + _PLATOON.pack(platoon_id) + head


def encode_beacon(beacon: Beacon, key: bytes | Signer | None = None) -> bytes:
    """Unauthenticated, with the tag of ``key`` (bytes: the sender's HMAC key), or signed
    by ``key`` (a :class:`onboard.runtime.pki.Signer`: version 3, in its platoon)."""
    if not 0 <= beacon.sender_id <= 0xFFFF or not 0 <= beacon.seq <= 0xFFFFFFFF:
        raise BeaconFormatError(f"sender id {beacon.sender_id} or sequence {beacon.seq} "
                                "does not fit the wire format")
    if beacon.mode not in _MODES:
        raise BeaconFormatError(f"beacon of sender {beacon.sender_id}: mode {beacon.mode!r} "
                                "is none of the wire format's")
    flags = ((0 if key is None else FLAG_AUTHENTICATED) | int(beacon.mode) << MODE_SHIFT
             | (FLAG_DETACHED if beacon.detached else 0))
    try:
        wire = _WIRE.pack(BEACON_VERSION, flags, beacon.sender_id, beacon.seq,
                          beacon.sent_s, beacon.position_m, beacon.speed_mps,
                          beacon.accel_mps2, beacon.position_conf_m, beacon.speed_conf_mps,
                          beacon.accel_conf_mps2, beacon.heading_conf_deg, NO_TAG)
    except (struct.error, OverflowError) as err:
        raise BeaconFormatError(f"beacon of sender {beacon.sender_id}: {err}") from None
    if key is None:
        return wire
    if isinstance(key, (bytes, bytearray)):
        return wire[:_BODY] + beacon_tag(bytes(key), wire[:_BODY])
    head = bytes((SIGNED_VERSION,)) + wire[1:_BODY] + key.hashed_id
    return head + key.sign(signed_data(key.platoon_id, head))


def decode_beacon(payload: bytes, keys: Verifier = None) -> Beacon:
    """``keys``: a mapping (sender id -> HMAC key): every beacon must be version 2 with a
    tag that verifies under its sender's key; a :class:`onboard.runtime.pki.TrustStore`:
    every beacon must be version 3, signed by its sender under a certificate the store
    believes, valid at the beacon's generation time. None: neither is checked (a platoon
    without authentication)."""
    version = payload[0] if payload else -1
    if version == SIGNED_VERSION:
        return _decode_signed(payload, keys)
    if len(payload) != BEACON_SIZE:
        raise BeaconFormatError(f"beacon of {len(payload)} bytes, expected {BEACON_SIZE} "
                                f"(version 2) or {SIGNED_SIZE} (version 3)")
    (version, flags, sender, seq, sent, pos, speed, accel, pos_conf, speed_conf, accel_conf,
     heading_conf, tag) = _WIRE.unpack(payload)
    if version != BEACON_VERSION:
        raise BeaconFormatError(f"beacon version {version}, expected {BEACON_VERSION} or "
                                f"{SIGNED_VERSION}")
    if flags & FLAGS_RESERVED:
        raise BeaconFormatError(f"beacon flags 0x{flags:02x}: reserved bits (4-7) set")
    if keys is not None and not isinstance(keys, Mapping):
        raise BeaconAuthError(f"beacon claiming sender {sender} is not signed (version 2), "
                              "the platoon signs with certificates")
    if keys is not None:
        key = keys.get(sender)
        if key is None:
            raise BeaconAuthError(f"beacon from sender {sender}, for whom there is no key")
        if not flags & FLAG_AUTHENTICATED:
            raise BeaconAuthError(f"unauthenticated beacon claiming sender {sender}")
        if not hmac.compare_digest(tag, beacon_tag(key, payload[:_BODY])):
            raise BeaconAuthError(f"beacon claiming sender {sender}: the tag does not verify")
    return Beacon(sender, seq, sent, pos, speed, accel, pos_conf, speed_conf, accel_conf,
                  heading_conf, _MODES[(flags & MODE_MASK) >> MODE_SHIFT],
                  bool(flags & FLAG_DETACHED))


def _decode_signed(payload: bytes, trust: Verifier) -> Beacon:
    if len(payload) != SIGNED_SIZE:
        raise BeaconFormatError(f"signed beacon of {len(payload)} bytes, expected "
                                f"{SIGNED_SIZE}")
    body = bytes((BEACON_VERSION,)) + payload[1:_BODY] + NO_TAG
    (_, flags, sender, seq, sent, pos, speed, accel, pos_conf, speed_conf, accel_conf,
     heading_conf, _) = _WIRE.unpack(body)
    if flags & FLAGS_RESERVED:
        raise BeaconFormatError(f"beacon flags 0x{flags:02x}: reserved bits (4-7) set")
    if not flags & FLAG_AUTHENTICATED:
        raise BeaconFormatError("signed beacon without flags bit 0")
    if isinstance(trust, Mapping):
        raise BeaconAuthError(f"beacon claiming sender {sender} is signed (version 3), the "
                              "platoon uses HMAC keys")
    if trust is not None:
        signer = payload[_BODY:_BODY + SIGNER_BYTES]
        head = payload[:_BODY + SIGNER_BYTES]
        why = trust.verify(sender, signer, signed_data(trust.platoon_id, head),
                           payload[_BODY + SIGNER_BYTES:], sent)
        if why is not None:
            raise BeaconAuthError(f"beacon claiming sender {sender}: {why}")
    return Beacon(sender, seq, sent, pos, speed, accel, pos_conf, speed_conf, accel_conf,
                  heading_conf, _MODES[(flags & MODE_MASK) >> MODE_SHIFT],
                  bool(flags & FLAG_DETACHED))


MAX_SENDER_ID = 0xFFFF  # the wire's u16


def load_keys(path: str) -> dict[int, bytes]:
    """A TOML file of ``[keys]`` sender id = hex key (at least 16 bytes each), readable by
    its owner only (as ssh refuses a private key others can read). KeyFileError, one line
    naming the file and what is wrong: unreadable, not UTF-8 TOML, group- or world-readable,
    no ``[keys]`` table, an id that is not one of the wire's senders (1-65535), the same id
    twice (``2`` and ``"02"``), a key that is not hex or is too short."""
    table = read_key_table(path, "beacon keys", "sender id = hex key")
    keys: dict[int, bytes] = {}
    for name, value in table.items():
        if not (name.isascii() and name.isdigit()) or not isinstance(value, str):
            raise KeyFileError(f"beacon keys {path}: {name} = ... is not id = \"hex key\"")
        sender = int(name)
        if not 1 <= sender <= MAX_SENDER_ID:
            raise KeyFileError(f"beacon keys {path}: sender id {name} is not one of the "
                               f"wire's (1-{MAX_SENDER_ID})")
        if sender in keys:
            raise KeyFileError(f"beacon keys {path}: sender {sender} has two keys")
        try:
            key = bytes.fromhex(value)
        except ValueError:
            raise KeyFileError(f"beacon keys {path}: the key of sender {sender} is not "
                               "hex") from None
        if len(key) < MIN_KEY_BYTES:
            raise KeyFileError(f"beacon keys {path}: the key of sender {sender} has "
                               f"{len(key)} bytes, fewer than {MIN_KEY_BYTES}")
        keys[sender] = key
    return keys


def write_keys(path: str, keys: Mapping[int, bytes]) -> None:
    """Owner-only permissions, whatever the file had: written beside it with mode 0600 and
    moved over it, so a reader sees the old file or the new one, never a part."""
    for sender, key in keys.items():
        if not 1 <= sender <= MAX_SENDER_ID or len(key) < MIN_KEY_BYTES:
            raise KeyFileError(f"beacon keys {path}: sender {sender} or its key of "
                               f"{len(key)} bytes cannot be written")
    write_owner_only(path, ("[keys]\n" + "".join(f'{s} = "{k.hex()}"\n'
                                                 for s, k in sorted(keys.items()))).encode())
