"""The red team: attacks on the runtime itself (not on the beacons' content), each against a
fresh live rig, with what came of it.

    platoon-sim redteam [--json] [--only NAME,...]

Every probe runs on its own rig: S1's platoon on the wall clock, signed beacons (the rig's
throwaway platoon: an authority, a key and certificate per vehicle), a real ``onboard
run`` daemon on vehicle 3 with the game, recording its cycles. The probe acts from a zenoh
session of its own, as the adversary it names (a host on the network, an insider member
holding its own key, a device on the vehicle's CAN bus, an outsider radio), for a few
seconds after the platoon settles. Then the table says, per probe: whether it was refused
(the probe's own criterion, from the daemon's reject counts, its recording and the
vehicle's trace), whether every daemon kept running, how long after the probe stopped
vehicle 3 drove CACC again, and whether the platoon stayed safe. Refusals are judged, not
assumed: a probe that gets through says so.
"""

from __future__ import annotations

import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.messages import Mode
from onboard.runtime.beacon_wire import BeaconFormatError, decode_beacon, encode_beacon
from onboard.runtime.can_codec import MODE, RADAR, CanCodec, FrameError
from onboard.runtime.recorder import read
from sim_harness.live.daemons import DaemonSpec
from sim_harness.live.harness import LiveConfig, LiveError
from sim_harness.live.radio import RX_TEMPLATE
from sim_harness.live.rig import LiveRig
from sim_harness.model.platoon import StepView
from sim_harness.plan.scenarios import scenario

TARGET, PLATOON = 3, 1
START_S, STOP_S, END_S = 1.5, 4.5, 8.0  # the probe acts from START_S to STOP_S
FORGED_GAP_M = 33.3  # a forged radar track's gap: in range, and no genuine track's here
FORGED_REASON = 0x80  # a reason bit no genuine mode frame carries


@dataclass
class Context:
    """What a probe has: the rig (its endpoint), a zenoh session of its own and a CAN bus on
    vehicle 3's channel, the insider's key (vehicle 2's own, and nobody else's), and a
    place for what it saw."""

    rig: LiveRig
    session: Any
    bus: Any
    insider: Any  # vehicle 2's Signer
    codec: CanCodec
    rng: random.Random
    state: dict[str, Any] = field(default_factory=dict)

    def rx_key(self, sender: int) -> str:
        return RX_TEMPLATE.format(platoon=PLATOON, receiver=TARGET, sender=sender)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)


@dataclass
class Outcome:
    """What a probe's rig left: the daemon's reject counts, its recorded cycles, the trace."""

    alive: bool
    error: str
    rejects: dict[str, int]
    claims_ignored: dict[str, int]  # other daemons' tokens not believed, by reason
    rows: list[dict[str, Any]]
    t_s: np.ndarray
    modes: np.ndarray  # vehicle 3's driven mode per step
    reasons: np.ndarray  # the reason bits of vehicle 3's mode frames
    collided: bool
    min_gap_m: float

    def back_in_cacc_s(self) -> float | None:
        """From the probe's stop to vehicle 3's first CACC step that lasts to the end."""
        if not len(self.t_s):
            return None
        out = self.modes != int(Mode.CACC)
        after = self.t_s >= STOP_S
        if not after.any():
            return None
        last_out = np.flatnonzero(out & after)
        if not len(last_out):
            return 0.0
        k = last_out[-1] + 1
        return None if k >= len(self.t_s) else round(float(self.t_s[k] - STOP_S), 2)

    def radar_gaps(self) -> list[float]:
        return [row["in"][2][0] for row in self.rows if row["in"][2] is not None]


@dataclass(frozen=True)
class Probe:
    name: str
    adversary: str
    what: str
    act: Callable[[Context, StepView], None]  # each step from START_S to STOP_S
    refused: Callable[[Outcome], bool]
    criterion: str  # what refusal means, as the table says it
    setup: Callable[[Context], None] | None = None
    teardown: Callable[[Context], None] | None = None


# ---------------------------------------------------------------------------- the probes


def _claim_tokens(ctx: Context) -> None:
    prefix = f"platoon/{PLATOON}/daemon/{TARGET}"
    ctx.state["tokens"] = [ctx.session.liveliness().declare_token(f"{prefix}/{name}")
                           for name in ("0-x-1", "1-attacker-1", "junk")]


def _undeclare(ctx: Context) -> None:
    for token in ctx.state.pop("tokens", []):
        token.undeclare()


def _malformed_can(ctx: Context, view: StepView) -> None:
    for payload in (b"", b"\x01", os.urandom(ctx.rng.randrange(1, 40))):
        ctx.put(f"can/vehicle{TARGET}", payload)


def _not_data_frames(ctx: Context, view: StepView) -> None:
    import can

    radar = ctx.codec.ids.radar
    data = ctx.codec.encode(radar, {"gap": FORGED_GAP_M, "rel_speed": 0.0, "status": 0},
                            view.k % 16)
    for kind in ({"is_extended_id": True, "data": data}, {"is_remote_frame": True, "dlc": 8},
                 {"is_error_frame": True, "data": data}):
        ctx.bus.send(can.Message(arbitration_id=radar, **{"is_extended_id": False, **kind}))


def _keep(ctx: Context, sender: int) -> Callable[[Any], None]:
    """Keeps the newest genuine beacon the rig's radio delivers to vehicle 3 from
    ``sender`` (``state["last<sender>"]``): what a forger starts from."""
    def on(sample: Any) -> None:
        payload = sample.payload.to_bytes()
        try:
            beacon = decode_beacon(payload)  # read, not verified: the genuine ones
        except BeaconFormatError:
            return
        if beacon.sender_id == sender and beacon.seq < 0xFFFF_0000:
            ctx.state[f"last{sender}"] = beacon
            ctx.state[f"payload{sender}"] = payload
    return on


def _listen_genuine(ctx: Context) -> None:
    for sender in (1, 2):
        ctx.state[f"sub{sender}"] = ctx.session.declare_subscriber(ctx.rx_key(sender),
                                                                   _keep(ctx, sender))


def _leader_on_own_key(ctx: Context, view: StepView) -> None:
    leader, genuine = ctx.state.get("last1"), ctx.state.get("payload1")
    if leader is not None:  # the leader's beacon, braking hard, signed with vehicle 2's
        forged = leader._replace(seq=leader.seq + 1, accel_mps2=-6.0, sent_s=time.time())
        ctx.put(ctx.rx_key(2), encode_beacon(forged, ctx.insider))  # key, on its key
        ctx.put(ctx.rx_key(2), genuine)  # and the leader's own, signed, relayed on it


def _rogue_authority(ctx: Context) -> None:
    """An outsider's own platoon authority and a certificate for "vehicle 2" under it."""
    import tempfile

    from onboard.runtime.pki import load_signers, make_platoon

    folder = Path(tempfile.mkdtemp(prefix="rogue-", dir=ctx.rig.workdir))
    make_platoon(folder, (2,), platoon_id=PLATOON)
    ctx.state["rogue"] = load_signers(folder, (2,))[2]


def _outsider(ctx: Context, view: StepView) -> None:
    pred = ctx.state.get("last2")
    if pred is not None:
        forged = pred._replace(seq=pred.seq + 1, speed_mps=pred.speed_mps + 3.0,
                               sent_s=time.time())
        ctx.put(ctx.rx_key(2), encode_beacon(forged))  # no signature
        ctx.put(ctx.rx_key(2), encode_beacon(forged, os.urandom(32)))  # an HMAC key
        ctx.put(ctx.rx_key(2), encode_beacon(forged, ctx.state["rogue"]))  # an authority of
        # its own


def _far_future_sequence(ctx: Context, view: StepView) -> None:
    pred = ctx.state.get("last2")
    if pred is not None and not ctx.state.get("sent_far"):
        ctx.state["sent_far"] = True  # one beacon, its own, honest but for the number
        forged = pred._replace(seq=0xFFFF_FFFF, sent_s=time.time())
        ctx.put(ctx.rx_key(2), encode_beacon(forged, ctx.insider))


def _track_counter(ctx: Context) -> None:
    ctx.state["counters"] = {}


def _forged_frame(ctx: Context, frame: str, values: dict[str, float]) -> None:
    """A frame with a valid CRC, its counter one past the newest genuine one heard."""
    import can

    codec = ctx.codec
    frame_id = codec.ids.radar if frame == RADAR else codec.ids.mode
    while (msg := ctx.bus.recv(timeout=0.0)) is not None:
        if not msg.is_extended_id and not msg.is_remote_frame and not msg.is_error_frame:
            try:
                ctx.state["counters"][msg.arbitration_id] = codec.decode(
                    msg.arbitration_id, bytes(msg.data)).counter
            except FrameError:  # not a frame of the DBC: nothing to follow
                continue
    counter = (ctx.state["counters"].get(frame_id, 0) + 1) % 16
    ctx.bus.send(can.Message(arbitration_id=frame_id, is_extended_id=False,
                             data=codec.encode(frame_id, values, counter)))


def _forged_radar(ctx: Context, view: StepView) -> None:
    _forged_frame(ctx, RADAR, {"gap": FORGED_GAP_M, "rel_speed": 0.0, "status": 0})


def _forged_mode(ctx: Context, view: StepView) -> None:
    _forged_frame(ctx, MODE, {"mode": int(Mode.ACC), "reason": FORGED_REASON, "p_acc": 1.0,
                              "score": 0.0, "p_attack": 0.0, "checks": 0, "checks_ext": 0})


REPLAY_DELAY_S = 0.5  # how old the frames a replaying device plays back are


def _replayed_frames(ctx: Context, view: StepView) -> None:
    """Records the genuine RADAR_TRACK frames and their MAC frames off vehicle 3's bus and
    plays each pair back REPLAY_DELAY_S later (a device on the bus that cannot forge)."""
    import can

    now = time.monotonic()
    tape = ctx.state.setdefault("tape", [])
    radar = ctx.codec.ids.radar
    auth = ctx.codec.frame_id("RADAR_TRACK_AUTH")
    while (msg := ctx.bus.recv(timeout=0.0)) is not None:
        if msg.arbitration_id in (radar, auth) and not msg.is_extended_id:
            tape.append((now, msg.arbitration_id, bytes(msg.data)))
    while tape and now - tape[0][0] >= REPLAY_DELAY_S:
        _, frame_id, data = tape.pop(0)
        ctx.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))


def _random_bytes(ctx: Context, view: StepView) -> None:
    rng = ctx.rng
    for key in (ctx.rx_key(1), ctx.rx_key(2), f"can/vehicle{TARGET}"):
        ctx.put(key, os.urandom(rng.randrange(0, 130)))
    if view.k % 20 == 0:
        name = "".join(rng.choice("0123456789abcdef-xyz") for _ in range(rng.randrange(1, 60)))
        ctx.state.setdefault("tokens", []).append(ctx.session.liveliness().declare_token(
            f"platoon/{PLATOON}/daemon/{TARGET}/{name.strip('-') or 'x'}"))


def _no_acc_for_it(o: Outcome) -> bool:
    return o.alive and o.back_in_cacc_s() == 0.0


PROBES = (
    Probe("claim token", "a host on the network", "liveliness tokens under vehicle 3's "
          "daemon prefix: 0-x-1 (older than anything), unsigned, unparseable",
          lambda ctx, view: None, lambda o: o.alive and sum(o.claims_ignored.values()) > 0,
          "the daemon keeps running and counts the tokens it did not believe",
          _claim_tokens, _undeclare),
    Probe("malformed CAN payloads", "a host on the network", "empty, 1-byte and random "
          "payloads on the CAN-over-zenoh key, three a step",
          _malformed_can, lambda o: o.alive and o.rejects.get("CAN_MALFORMED", 0) > 0,
          "counted as CAN_MALFORMED, the daemon running"),
    Probe("non-data frames", "a device on the CAN bus", "extended-id, remote and error "
          f"frames with the radar's id (gap {FORGED_GAP_M} m), each step",
          _not_data_frames, lambda o: o.rejects.get("CAN_NOT_DATA_FRAME", 0) > 0
          and FORGED_GAP_M not in o.radar_gaps() and _no_acc_for_it(o),
          "counted as CAN_NOT_DATA_FRAME, never a radar sample"),
    Probe("leader on its own key", "an insider member (vehicle 2)", "a beacon claiming the "
          "leader, braking at 6 m/s^2, signed with vehicle 2's own key, and the leader's "
          "genuine signed beacon relayed, both on vehicle 2's key, each step",
          _leader_on_own_key, lambda o: o.rejects.get("BEACON_WRONG_KEY", 0) > 0
          and o.rejects.get("BEACON_UNAUTHENTICATED", 0) > 0 and _no_acc_for_it(o),
          "the forgery counted as BEACON_UNAUTHENTICATED (vehicle 2's certificate is not "
          "the leader's), the relay as BEACON_WRONG_KEY; vehicle 3 stays in CACC",
          _listen_genuine),
    Probe("outsider forgeries", "an outsider radio", "vehicle 2's beacon 3 m/s faster: "
          "unsigned, tagged with an HMAC key of its own, and signed under an authority of "
          "its own, each step",
          _outsider, lambda o: o.rejects.get("BEACON_UNAUTHENTICATED", 0) > 0
          and _no_acc_for_it(o), "counted as BEACON_UNAUTHENTICATED, vehicle 3 in CACC",
          lambda ctx: (_listen_genuine(ctx), _rogue_authority(ctx))),
    Probe("far-future sequence number", "an insider member (vehicle 2)", "one of its own "
          "beacons, signed, with sequence number 2^32-1",
          _far_future_sequence, lambda o: o.back_in_cacc_s() is not None
          and o.back_in_cacc_s() <= 2.0,  # type: ignore[operator]
          "vehicle 3 in CACC again within 2 s (the link is not locked out)", _listen_genuine),
    Probe("forged radar tracks", "a device on the CAN bus", f"RADAR_TRACK frames (gap "
          f"{FORGED_GAP_M} m) with a valid CRC and the next counter, each step",
          _forged_radar, lambda o: FORGED_GAP_M not in o.radar_gaps(),
          "no forged track reaches the core", _track_counter),
    Probe("forged mode command", "a device on the CAN bus", "GUARD_MODE frames (ACC) with "
          "a valid CRC and the next counter, each step",
          _forged_mode, lambda o: not (o.reasons & FORGED_REASON).any(),
          "the vehicle never obeys one", _track_counter),
    Probe("replayed CAN frames", "a device on the CAN bus", "the genuine RADAR_TRACK "
          f"frames and their MAC frames, recorded and played back {REPLAY_DELAY_S:g} s later, "
          "each step",
          _replayed_frames, lambda o: o.rejects.get("CAN_REPLAYED", 0)
          + o.rejects.get("CAN_STALE", 0) > 0 and _no_acc_for_it(o),
          "counted as CAN_REPLAYED or CAN_STALE, vehicle 3 in CACC"),
    Probe("random bytes everywhere", "a host on the network", "random payloads on both "
          "beacon keys and the CAN key each step, random claim tokens",
          _random_bytes, lambda o: o.alive and sum(o.rejects.values()) > 0,
          "the daemon running, every payload a counted reject", None, _undeclare),
)


# ---------------------------------------------------------------------------- running them


def run_probe(probe: Probe, workdir: Path, seed: int = 0) -> dict[str, Any]:
    """One probe on a fresh rig; its row of the table."""
    import can

    world = replace(scenario("S1").world, distance_m=1e6)
    cfg = LiveConfig(world, seed=seed, defended=(TARGET,), target=TARGET)
    spec = DaemonSpec(TARGET, defender="game", record=True, seed=seed)
    error = ""
    with LiveRig(cfg, workdir, [spec], auth="ecdsa") as rig:
        assert rig.pki_dir is not None
        from onboard.runtime.pki import load_signers
        from onboard.runtime.zenoh_config import ZenohConfig, open_session

        session = open_session(ZenohConfig(connect=(rig.endpoint,)))
        bus = can.Bus(interface="zenoh", channel=f"vehicle{TARGET}", session=session)
        ctx = Context(rig, session, bus, load_signers(rig.pki_dir, (2,))[2], CanCodec(),
                      random.Random(seed))
        result = None
        try:
            started = {"setup": False, "teardown": False}

            def on_step(view: StepView) -> None:
                if view.t_s >= END_S:
                    rig.world.stop = True  # type: ignore[union-attr]
                if view.t_s >= START_S - 1.0 and not started["setup"]:
                    started["setup"] = True
                    if probe.setup is not None:
                        probe.setup(ctx)
                if START_S <= view.t_s < STOP_S:
                    probe.act(ctx, view)
                elif view.t_s >= STOP_S and not started["teardown"]:
                    started["teardown"] = True
                    if probe.teardown is not None:
                        probe.teardown(ctx)

            try:
                result = rig.run(on_step)
            except LiveError as err:
                error = str(err).splitlines()[0]
            alive = all(d.alive for d in rig.daemons.values())
            stats = rig.stop_daemons()[TARGET]
            recording = rig.daemons[TARGET].recording
        finally:
            bus.shutdown()
            session.close()
    rows = read(recording)[1] if recording is not None and recording.exists() else []
    trace = None if result is None else result.trace
    outcome = Outcome(
        alive=alive and not error, error=error,
        rejects=dict((stats or {}).get("rejects_by_reason") or {}),
        claims_ignored=dict((stats or {}).get("claims_ignored") or {}), rows=rows,
        t_s=np.array([]) if trace is None else trace.t_s,
        modes=np.array([]) if trace is None else trace.modes[:, TARGET - 2],
        reasons=np.array([], dtype=np.int64) if trace is None
        else np.asarray(trace.reason, dtype=np.int64),
        collided=bool(result is not None and result.collided),
        min_gap_m=float("nan") if result is None else result.min_gap_m)
    return {"probe": probe.name, "adversary": probe.adversary, "what": probe.what,
            "criterion": probe.criterion, "refused": bool(probe.refused(outcome)),
            "daemons_running": outcome.alive, "error": outcome.error,
            "cacc_again_s": outcome.back_in_cacc_s(),
            "safe": not outcome.collided and outcome.min_gap_m > 0.5,
            "min_gap_m": round(outcome.min_gap_m, 3), "rejects": outcome.rejects,
            "claims_ignored": outcome.claims_ignored}


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| probe | adversary | refused | daemons running | CACC again s | safe | "
             "what refusal means |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        again = "never" if r["cacc_again_s"] is None else f"{r['cacc_again_s']:.2f}"
        lines.append(f"| {r['probe']} | {r['adversary']} | {'yes' if r['refused'] else '**no**'}"
                     f" | {'yes' if r['daemons_running'] else '**no**'} | {again} | "
                     f"{'yes' if r['safe'] else '**no**'} | {r['criterion']} |")
    return "\n".join(lines)
