"""A guard's cycle as messages: what it measured, each beacon and its verdict, the guard's
outputs and the GUARD_MODE frame. One builder, fed the same way by the daemon
(``[recorder] mcap``), by ``onboard export`` (a JSON-lines recording), by the virtual world
(the cores it runs in-process) and by the live rig (its daemons' recordings as they grow).

Outputs come as the recorder encodes them (:func:`onboard.runtime.recorder.encode_outputs`),
so a recording and a running core give the same messages. The mode frame is what the
guard's command encodes to through the DBC, decoded again (what a vehicle on the bus reads).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

from onboard.core.checks import CHECK_NAMES, failed_checks
from onboard.core.config import CycleConfig
from onboard.core.cycle import _accept_beacons, initial_state
from onboard.core.features import CHECK_FEATURES, FEATURE_NAMES
from onboard.core.guard import guard
from onboard.core.messages import Beacon, CycleInputs, Mode, Reason, Reject
from onboard.runtime.can_codec import CanCodec
from onboard.runtime.can_edge import mode_values
from onboard.viz.schemas import vehicle_topic

Message = tuple[str, dict[str, Any]]  # (topic, message)

_FIRST_CHECK = FEATURE_NAMES.index(CHECK_FEATURES[0])
assert len(CHECK_FEATURES) == len(CHECK_NAMES)
_REASONS = [(int(r), r.name) for r in Reason if r]
_MODE_NAMES = {int(m): m.name for m in Mode}
_isfinite = math.isfinite


def num(value: float | None) -> float | None:
    """A float for JSON: None where not known or not finite."""
    if value is None:
        return None
    value = float(value)
    return value if _isfinite(value) else None


@functools.cache
def reason_names(bits: int) -> list[str]:
    """The names of a reason's bits (cached: a cycle's reason is one of a few; callers
    must not change the list)."""
    return [name for bit, name in _REASONS if bits & bit]


class BeaconVerdicts:
    """Each beacon's verdict, by the core's own acceptance (``onboard.core.cycle``) run
    beacon by beacon on a shadow of what the guard holds: the same verdicts the cycle
    reached, as long as it is fed every cycle's inputs from the first."""

    def __init__(self, cfg: CycleConfig) -> None:
        self.cfg = cfg
        self._state = initial_state(0.0)

    def judge(self, inputs: CycleInputs) -> list[Reject | None]:
        state, cfg = self._state, self.cfg
        verdicts: list[Reject | None] = []
        for beacon in inputs.beacons:
            refused: list[Reject] = []
            pred, leader, checks = _accept_beacons(state, inputs._replace(beacons=(beacon,)),
                                                   cfg, refused)
            state = state._replace(pred=pred, leader=leader, checks=checks)
            verdicts.append(refused[0] if refused else None)
        self._state = state
        return verdicts


class GuardTopics:
    """The messages of one vehicle's guard, cycle by cycle."""

    def __init__(self, vehicle: int, cfg: CycleConfig, codec: CanCodec | None = None,
                 time_offset_s: float = 0.0) -> None:
        """``time_offset_s``: subtracted from the cycle's clock for the log time (a rig's
        daemon runs on the wall clock, its run on scenario time)."""
        self.vehicle = vehicle
        self.cfg = cfg
        self.codec = codec or CanCodec()
        self.time_offset_s = time_offset_s
        self.verdicts = BeaconVerdicts(cfg)
        self.topics = {leaf: vehicle_topic(vehicle, leaf)
                       for leaf in ("measured", "beacons", "guard", "can/GUARD_MODE")}
        self._mode_id = self.codec.frame_id("GUARD_MODE")

    def cycle(self, k: int, inputs: CycleInputs, out: Sequence[Any],
              falsified: Sequence[bool | None] | None = None, frame: bool = True,
              at_s: float | None = None) -> list[tuple[float, str, dict[str, Any]]]:
        """(log time, topic, message) of cycle ``k``: ``out`` as the recorder encodes the
        outputs; ``falsified``: a simulated world's truth of each beacon (None: unknown);
        ``frame``: whether to give the mode frame (a live rig reads the real ones);
        ``at_s``: the log time (the virtual world's scenario time, where the vehicle's own
        clock may be off), else the cycle's clock less ``time_offset_s``."""
        t = inputs.now_s - self.time_offset_s if at_s is None else at_s
        v = self.vehicle
        topics = self.topics
        messages: list[tuple[float, str, dict[str, Any]]] = [
            (t, topics["measured"], self._measured(t, inputs))]
        verdicts = self.verdicts.judge(inputs)
        for i, (beacon, verdict) in enumerate(zip(inputs.beacons, verdicts, strict=True)):
            messages.append((t, topics["beacons"], beacon_message(
                t, v, inputs.now_s, beacon, verdict,
                None if falsified is None else falsified[i])))
        mode, reason, p_acc, profile, beta, eps, (score, report), rejected, features = out
        p_attack = 0.0 if profile is None else float(profile[0])
        checks = 0 if features is None else failed_checks(features)  # type: ignore[arg-type]
        messages.append((t, topics["guard"], {
            "t_s": t, "vehicle": v, "cycle": k, "mode": _MODE_NAMES[mode],
            "reason": int(reason), "reasons": reason_names(int(reason)), "p_acc": num(p_acc),
            "p_acc_given_r": None if profile is None else num(profile[1]),
            "p_acc_given_nr": None if profile is None else num(profile[2]),
            "p_attack": None if profile is None else num(profile[0]),
            "beta_s": num(beta), "spacing_error_m": num(eps), "score": num(score),
            "report": bool(report),
            "checks": [] if features is None else [
                {"name": name, "z": z if _isfinite(z) else None, "failed": bool(checks >> i & 1)}
                for i, (name, z) in enumerate(zip(CHECK_NAMES, features[_FIRST_CHECK:],
                                                  strict=True))],
            "failed_checks": [name for i, name in enumerate(CHECK_NAMES) if checks >> i & 1],
            "chance_tpr": self.cfg.rates.tpr, "chance_fpr": self.cfg.rates.fpr,
            "features": None if features is None else {
                name: x if _isfinite(x) else None
                for name, x in zip(FEATURE_NAMES, features, strict=True)},
            "rejected": [Reject(r).name for r in rejected]}))
        if frame:
            command = guard(Mode(mode), Reason(reason), p_acc, score, p_attack, checks)
            data = self.codec.encode(self._mode_id, mode_values(command), k)
            messages.append((t, topics["can/GUARD_MODE"],
                             mode_frame_message(self.codec, t, v, data)))
        return messages

    def _measured(self, t: float, inputs: CycleInputs) -> dict[str, Any]:
        radar, ego = inputs.radar, inputs.ego
        return {"t_s": t, "vehicle": self.vehicle,
                "radar": None if radar is None else {
                    "gap_m": num(radar.gap_m), "rel_speed_mps": num(radar.rel_speed_mps),
                    "sensor_ok": bool(radar.sensor_ok),
                    "t_s": num(radar.t_s - self.time_offset_s)},
                "ego": None if ego is None else {
                    "speed_mps": num(ego.speed_mps), "accel_mps2": num(ego.accel_mps2),
                    "position_m": num(ego.position_m),
                    "t_s": num(ego.t_s - self.time_offset_s)}}


def mode_frame_message(codec: CanCodec, t_s: float, vehicle: int, data: bytes
                       ) -> dict[str, Any]:
    """A GUARD_MODE frame's message, decoded through the DBC (a malformed frame raises the
    codec's FrameError: the caller counts it)."""
    frame_id = codec.frame_id("GUARD_MODE")
    decoded = codec.decode(frame_id, data)
    return {"t_s": t_s, "vehicle": vehicle, "frame_id": frame_id, "data": data.hex(),
            "mode": _MODE_NAMES[int(decoded.values["mode"])],
            "signals": {name: float(value) for name, value in decoded.values.items()}}


def beacon_message(t_s: float, receiver: int, now_s: float, b: Beacon, verdict: Reject | None,
                   falsified: bool | None) -> dict[str, Any]:
    return {"t_s": t_s, "receiver": receiver, "sender": int(b.sender_id), "seq": int(b.seq),
            "sent_s": num(b.sent_s), "age_s": num(now_s - b.sent_s),
            "position_m": num(b.position_m), "speed_mps": num(b.speed_mps),
            "accel_mps2": num(b.accel_mps2), "position_conf_m": num(b.position_conf_m),
            "speed_conf_mps": num(b.speed_conf_mps),
            "accel_conf_mps2": num(b.accel_conf_mps2),
            "mode": _MODE_NAMES[int(b.mode)],
            "detached": bool(b.detached),
            "verdict": "ACCEPTED" if verdict is None else verdict.name, "falsified": falsified}

