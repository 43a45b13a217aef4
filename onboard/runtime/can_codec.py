"""The vehicle-side CAN frames (dbc/platoon_vehicle.dbc): strict codec, counters, checksums.

Pure: bytes in, values or a reject reason out; values in, bytes out. The bus is elsewhere.
Frames are known by their DBC message names; their ids and the enum values of their
signals (the VAL_ tables) are read from the DBC, never copied into Python.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

from onboard.core.messages import Mode, Reject
from onboard.runtime.resources import dbc_path as dbc_path_default

# The messages the daemon reads and writes, by their DBC names
RADAR, EGO, MODE, STATUS = "RADAR_TRACK", "EGO_STATE", "GUARD_MODE", "GUARD_STATUS"
POSITION = "EGO_POSITION"  # optional: a DBC without it leaves the gap checks off
NO_FRAME = -1
COUNTER_MODULO = 16


class CanCodecError(ValueError):
    """A frame that cannot be encoded (a value outside its signal's range)."""


class FrameError(ValueError):
    def __init__(self, reason: Reject, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial value and final XOR 0xFF."""
    crc = 0xFF
    for byte in data:
        crc = _CRC8[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, data: bytes) -> int:
    """Over the two id bytes (little endian) and data bytes 0-6; byte 7 carries it."""
    return crc8_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[:7]))


class Decoded(NamedTuple):
    frame_id: int
    name: str  # the DBC message name
    values: dict[str, float]
    counter: int


class FrameIds(NamedTuple):
    """The ids of the daemon's frames, as the DBC gives them."""

    radar: int
    ego: int
    mode: int
    status: int
    position: int = NO_FRAME  # EGO_POSITION's, where the DBC has it


class _Field(NamedTuple):
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    integer: bool  # scale 1, offset 0: decode to int as cantools does


class CompiledMessage:
    """One DBC message as shifts and masks, built from cantools' own signal definitions:
    the per-cycle path, checked against cantools' strict codec in the tests. Little-endian
    signals only (the DBC has no other); anything else keeps cantools."""

    def __init__(self, message: Any) -> None:
        self.name = message.name
        self.length = message.length
        fields = []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
                raise ValueError(f"{message.name}.{sig.name}: not a plain little-endian signal")
            fields.append(_Field(sig.name, sig.start, sig.length, sig.is_signed,
                                 float(sig.scale), float(sig.offset), sig.minimum, sig.maximum,
                                 sig.scale == 1 and sig.offset == 0))
        self.fields = tuple(fields)

    def encode(self, values: dict[str, Any]) -> bytes:
        word = 0
        for f in self.fields:
            value = values[f.name]
            if (f.minimum is not None and value < f.minimum) or (
                    f.maximum is not None and value > f.maximum) or value != value:
                raise CanCodecError(f"{self.name}.{f.name} = {value} outside "
                                    f"[{f.minimum}, {f.maximum}]")
            raw = round((value - f.offset) / f.scale)
            word |= (raw & ((1 << f.length) - 1)) << f.start
        return word.to_bytes(self.length, "little")

    def decode(self, data: bytes) -> dict[str, float]:
        word = int.from_bytes(data, "little")
        out: dict[str, float] = {}
        for f in self.fields:
            raw = (word >> f.start) & ((1 << f.length) - 1)
            if f.signed and raw >> (f.length - 1):
                raw -= 1 << f.length
            out[f.name] = raw if f.integer else raw * f.scale + f.offset
        return out


class CanCodec:
    """Strict codec of the DBC (loaded by cantools), plus the checksum and counter discipline.

    Frames are encoded and decoded by :class:`CompiledMessage`, derived from cantools'
    signal definitions; ``strict_encode``/``strict_decode`` are cantools itself.
    """

    def __init__(self, dbc_path: Path | str | None = None) -> None:
        import cantools

        if dbc_path is None:
            dbc_path = dbc_path_default()

        try:
            self.db = cantools.database.load_file(str(dbc_path), strict=True)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as err:
            raise CanCodecError(f"{dbc_path}: cannot load the DBC strictly: {err}") from err
        self._messages = {m.frame_id: m for m in self.db.messages}
        names = {m.name: m for m in self.db.messages}
        missing = [n for n in (RADAR, EGO, MODE, STATUS) if n not in names]
        if missing:
            raise CanCodecError(f"{dbc_path}: no message {', '.join(missing)}")
        self.ids = FrameIds(*(names[n].frame_id for n in (RADAR, EGO, MODE, STATUS)),
                            names[POSITION].frame_id if POSITION in names else NO_FRAME)
        self._by_name = {n: m.frame_id for n, m in names.items()}
        # SecOC-style MAC frames (<NAME>_AUTH): no counter or checksum of their own
        self._authenticators = frozenset(m.frame_id for m in self.db.messages
                                         if m.name.endswith("_AUTH"))
        try:
            self._compiled = {i: CompiledMessage(m) for i, m in self._messages.items()}
        except ValueError as err:
            raise CanCodecError(f"{dbc_path}: {err}") from err
        modes = self.choices(MODE, "mode")
        if modes != {m.name: int(m) for m in Mode}:
            raise CanCodecError(f"{dbc_path}: {MODE}.mode values {modes} are not the core's "
                                f"modes {({m.name: int(m) for m in Mode})}")
        self.radar_ok = self.choice(RADAR, "status", "OK")
        self.states = self.choices(STATUS, "state")

    def frame_id(self, name: str) -> int:
        try:
            return self._by_name[name]
        except KeyError:
            raise CanCodecError(f"no message {name!r} in the DBC") from None

    def choices(self, message: str, signal: str) -> dict[str, int]:
        """A signal's value table (VAL_), label -> value."""
        sig = self._messages[self.frame_id(message)].get_signal_by_name(signal)
        return {str(label): int(value) for value, label in (sig.choices or {}).items()}

    def choice(self, message: str, signal: str, label: str) -> int:
        table = self.choices(message, signal)
        if label not in table:
            raise CanCodecError(f"{message}.{signal} has no value {label!r} in the DBC "
                                f"(it has {', '.join(table)})")
        return table[label]

    def encode(self, frame: int | str, values: dict[str, Any], counter: int) -> bytes:
        """``frame``: a DBC message name or a frame id."""
        frame_id = self._by_name[frame] if isinstance(frame, str) else frame
        compiled = self._compiled[frame_id]
        try:
            data = bytearray(compiled.encode({**values, "counter": counter % COUNTER_MODULO,
                                              "checksum": 0}))
        except KeyError as err:
            raise CanCodecError(f"{compiled.name}: no value for signal {err}") from err
        data[7] = frame_checksum(frame_id, data)
        return bytes(data)

    def strict_encode(self, frame: int | str, values: dict[str, Any], counter: int) -> bytes:
        """The same frame through cantools' strict encoder (the reference)."""
        frame_id = self._by_name[frame] if isinstance(frame, str) else frame
        message = self._messages[frame_id]
        full = {**values, "counter": counter % COUNTER_MODULO, "checksum": 0}
        try:
            data = bytearray(message.encode(full, strict=True, scaling=True))
        except Exception as err:  # cantools raises EncodeError / KeyError
            raise CanCodecError(f"{message.name}: {err}") from err
        data[7] = frame_checksum(frame_id, data)
        return bytes(data)

    def strict_decode(self, frame_id: int, data: bytes) -> dict[str, Any]:
        return self._messages[frame_id].decode(data, decode_choices=False, scaling=True)

    def decode(self, frame_id: int, data: bytes) -> Decoded:
        message = self._messages.get(frame_id)
        if message is None:
            raise FrameError(Reject.CAN_UNKNOWN_ID, f"unknown frame id 0x{frame_id:X}")
        if len(data) != message.length:
            raise FrameError(Reject.CAN_BAD_LENGTH, f"{message.name}: {len(data)} bytes, "
                             f"expected {message.length}")
        if frame_id in self._authenticators:  # no counter, no CRC: read by onboard.runtime
            raise FrameError(Reject.CAN_UNAUTHENTICATED,  # .secoc with the frame before it
                             f"{message.name}: an authenticator, not a data frame")
        if data[7] != frame_checksum(frame_id, data):
            raise FrameError(Reject.CAN_BAD_CHECKSUM, f"{message.name}: bad checksum")
        compiled = self._compiled[frame_id]
        values = compiled.decode(data)
        for f in compiled.fields:
            value = values[f.name]
            if (f.minimum is not None and value < f.minimum) or (
                    f.maximum is not None and value > f.maximum):
                raise FrameError(Reject.CAN_OUT_OF_RANGE,
                                 f"{message.name}.{f.name} = {value} outside "
                                 f"[{f.minimum}, {f.maximum}]")
        return Decoded(frame_id, message.name, values, int(values["counter"]))


class StreamState(NamedTuple):
    """Counter discipline of one periodic input frame."""

    last_counter: int | None
    good_in_a_row: int
    valid: bool


NEW_STREAM = StreamState(None, 0, False)


def stream_update(state: StreamState, counter: int, hysteresis: int = 2
                  ) -> tuple[StreamState, Reject | None]:
    """A frame whose counter is not the last one + 1 is refused and breaks the run of good
    frames; the stream is valid again after ``hysteresis`` good frames in a row."""
    if state.last_counter is not None and counter != (state.last_counter + 1) % COUNTER_MODULO:
        return StreamState(counter, 0, False), Reject.CAN_COUNTER_JUMP
    good = state.good_in_a_row + 1
    return StreamState(counter, good, state.valid or good >= hysteresis), None
