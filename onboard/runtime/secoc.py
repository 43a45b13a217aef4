"""SecOC-style authenticated CAN frames (AUTOSAR SecOC, its secured I-PDU collection: the
authentic frame as it was, and a cryptographic frame beside it), for the frames an
attacker on the bus would forge: RADAR_TRACK, EGO_STATE, EGO_POSITION (the daemon's
inputs) and GUARD_MODE (its command).

An 8-byte classic frame has no room for a MAC beside its signals, so each secured frame is
followed on the bus by its ``<NAME>_AUTH`` frame (dbc/platoon_vehicle.dbc), from the same
sender:

    freshness : 0|24   the freshness value's low 24 bits (ms of the vehicle's time base)
    mac       : 24|32  AES-128 CMAC, truncated to 32 bits (SecOC's common 24-64), over
                       b"platoon-guard secoc\\0" + u16 frame id + the frame's 8 bytes
                       + u64 full freshness value (big endian)

The freshness value is time-based (the sender's clock in ms, strictly increasing per frame
id): a receiver rebuilds the full value from its own clock and the low 24 bits, and takes
a frame only if the MAC verifies under the sending node's key, the value is newer than the
stream's last (else CAN_REPLAYED) and neither older than ``secoc_max_age_s`` nor further
ahead than ``secoc_skew_s`` (else CAN_STALE); a secured frame whose MAC frame does not
follow, or one that does not verify, is CAN_UNAUTHENTICATED. A sender that restarts keeps
counting with its clock, so nothing locks out.

Keys are per sending node, as the DBC names them (RADAR, EGO, GUARD), 16 bytes each, in a
TOML file ``[keys] RADAR = "hex"`` readable by its owner only. Without keys the frames
keep their CRC and counter only (counter-only mode, for benches), and GUARD_STATUS says so.
"""

from __future__ import annotations

import hmac
import os
import struct
import time
from collections.abc import Callable, Mapping
from typing import Any

from cryptography.hazmat.primitives.cmac import CMAC

from onboard.core.messages import Reject
from onboard.runtime.secrets import KeyFileError, read_key_table, write_owner_only

SECURED = ("RADAR_TRACK", "EGO_STATE", "EGO_POSITION", "GUARD_MODE")
AUTH_SUFFIX = "_AUTH"
DOMAIN = b"platoon-guard secoc\0"
KEY_BYTES = 16  # AES-128
HELD = 4  # secured frames of one id held for their MAC frame at most
FV_BITS = 24
_FV_MASK = (1 << FV_BITS) - 1
_HEAD = struct.Struct(">H")
_FV = struct.Struct(">Q")


def load_secoc_keys(path: str, nodes: tuple[str, ...] = ("RADAR", "EGO", "GUARD")
                    ) -> dict[str, bytes]:
    """``[keys]`` node = hex key (16 bytes) for each of ``nodes``; owner-only. KeyFileError,
    one line naming the file and what is wrong."""
    table = read_key_table(path, "CAN keys", "node = hex key")
    keys: dict[str, bytes] = {}
    for name, value in table.items():
        if name not in nodes or not isinstance(value, str):
            raise KeyFileError(f"CAN keys {path}: {name} = ... is not one of the nodes "
                               f"{', '.join(nodes)} = \"hex key\"")
        try:
            key = bytes.fromhex(value)
        except ValueError:
            raise KeyFileError(f"CAN keys {path}: the key of {name} is not hex") from None
        if len(key) != KEY_BYTES:
            raise KeyFileError(f"CAN keys {path}: the key of {name} has {len(key)} bytes, "
                               f"AES-128 takes {KEY_BYTES}")
        keys[name] = key
    missing = [n for n in nodes if n not in keys]
    if missing:
        raise KeyFileError(f"CAN keys {path}: no key for {', '.join(missing)}")
    return keys


def write_secoc_keys(path: str, keys: Mapping[str, bytes] | None = None) -> dict[str, bytes]:
    """Fresh keys (or ``keys``) for RADAR, EGO and GUARD, owner-only, written atomically."""
    keys = dict(keys) if keys is not None else {n: os.urandom(KEY_BYTES)
                                                for n in ("RADAR", "EGO", "GUARD")}
    write_owner_only(path, ("[keys]\n" + "".join(
        f'{n} = "{k.hex()}"\n' for n, k in sorted(keys.items()))).encode())
    return keys


class SecOc:
    """Both sides of the secured frames on one bus: ``protect`` gives the cryptographic
    frame to send after a secured one; ``hold`` and ``check`` pair what comes in."""

    def __init__(self, keys: Mapping[str, bytes], codec: Any, max_age_s: float = 0.1,
                 skew_s: float = 0.05, clock: Callable[[], float] = time.time) -> None:
        from cryptography.hazmat.primitives.ciphers import algorithms

        self.max_age_ms, self.skew_ms = max_age_s * 1e3, skew_s * 1e3
        self.clock = clock
        by_name = {m.name: m for m in codec.db.messages}
        self.auth_of: dict[int, int] = {}  # secured frame id -> its MAC frame's id
        self.data_of: dict[int, int] = {}  # MAC frame id -> the secured frame's id
        self._cipher: dict[int, Any] = {}  # secured frame id -> the sender's AES key
        for name in SECURED:
            data, auth = by_name.get(name), by_name.get(name + AUTH_SUFFIX)
            if data is None or auth is None:
                raise KeyFileError(f"the DBC has no {name} or {name}{AUTH_SUFFIX}: it cannot "
                                   "carry authenticated frames")
            sender = (data.senders or [""])[0]
            if sender not in keys:
                raise KeyFileError(f"no CAN key for {sender}, who sends {name}")
            self.auth_of[data.frame_id] = auth.frame_id
            self.data_of[auth.frame_id] = data.frame_id
            self._cipher[data.frame_id] = algorithms.AES(keys[sender])
        self._last_sent: dict[int, int] = {}
        self._last_taken: dict[int, int] = {}
        # per secured id the frames held for their MAC frame (a few: a forged frame that
        # comes between a frame and its MAC frame must not push the genuine one out)
        self._pending: dict[int, list[tuple[bytes, float]]] = {}

    def mac(self, frame_id: int, data: bytes, fv: int) -> bytes:
        c = CMAC(self._cipher[frame_id])
        c.update(DOMAIN + _HEAD.pack(frame_id) + bytes(data) + _FV.pack(fv))
        return c.finalize()[:4]

    def protect(self, frame_id: int, data: bytes) -> tuple[int, bytes]:
        """The MAC frame (its id, its 8 bytes) to send right after ``data``."""
        fv = max(int(self.clock() * 1e3), self._last_sent.get(frame_id, -1) + 1)
        self._last_sent[frame_id] = fv
        return self.auth_of[frame_id], ((fv & _FV_MASK).to_bytes(3, "little")
                                        + self.mac(frame_id, data, fv) + b"\0")

    def hold(self, frame_id: int, data: bytes) -> Reject | None:
        """A secured frame came: held until its MAC frame (the last HELD of an id); the
        oldest, pushed out, never had one and is CAN_UNAUTHENTICATED."""
        held = self._pending.setdefault(frame_id, [])
        held.append((bytes(data), self.clock()))
        if len(held) > HELD:
            del held[0]
            return Reject.CAN_UNAUTHENTICATED
        return None

    def expire(self) -> list[Reject]:
        """Held frames older than the allowed age whose MAC frame never came."""
        now = self.clock()
        out: list[Reject] = []
        for held in self._pending.values():
            while held and (now - held[0][1]) * 1e3 > self.max_age_ms:
                del held[0]
                out.append(Reject.CAN_UNAUTHENTICATED)
        return out

    def check(self, auth_id: int, auth: bytes) -> tuple[int, bytes] | Reject:
        """A MAC frame came: the secured frame it authenticates (id, bytes), or why not."""
        frame_id = self.data_of[auth_id]
        held = self._pending.get(frame_id) or []
        if not held or len(auth) != 8:
            return Reject.CAN_UNAUTHENTICATED
        now_ms = int(self.clock() * 1e3)
        low = int.from_bytes(auth[:3], "little")
        fv = now_ms - ((now_ms - low) & _FV_MASK)  # the newest value with these low bits
        if fv + (1 << (FV_BITS - 1)) < now_ms:  # ...or the next, if that is nearer
            fv += 1 << FV_BITS
        if fv - now_ms > (1 << (FV_BITS - 1)):
            fv -= 1 << FV_BITS
        for k in range(len(held) - 1, -1, -1):  # the newest first: the frame just before
            data = held[k][0]
            if hmac.compare_digest(auth[3:7], self.mac(frame_id, data, fv)):
                del held[k]
                break
        else:
            return Reject.CAN_UNAUTHENTICATED
        if fv <= self._last_taken.get(frame_id, -1):
            return Reject.CAN_REPLAYED
        if now_ms - fv > self.max_age_ms or fv - now_ms > self.skew_ms:
            return Reject.CAN_STALE
        self._last_taken[frame_id] = fv
        return frame_id, data
