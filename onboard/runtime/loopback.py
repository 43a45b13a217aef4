"""Loopback inputs for ``onboard profile`` and tests: a separate process that plays the
vehicle around the daemon (predecessor and leader beacons over zenoh, radar and ego frames
over a zenoh CAN bus) at 100 Hz on absolute deadlines, honest and steady."""

from __future__ import annotations

import argparse
import random
import time
from typing import Any

from onboard.core.messages import Beacon
from onboard.runtime.beacon_wire import encode_beacon
from onboard.runtime.can_codec import EGO, POSITION, RADAR, CanCodec
from onboard.runtime.signals import stop_on_signals
from onboard.runtime.v2v_edge import open_publisher
from onboard.runtime.zenoh_config import ZenohConfig, open_session

SPEED_MPS = 25.0
GAP_M = 2.0


def main(argv: list[str] | None = None) -> int:
    import can

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--v2v-connect", required=True)
    parser.add_argument("--can-connect", required=True)
    parser.add_argument("--channel", default="vehicle3")
    parser.add_argument("--platoon", type=int, default=1)
    parser.add_argument("--senders", default="1,2", help="leader,predecessor ids")
    parser.add_argument("--duration-s", type=float, default=600.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pki", help="sign each sender's beacons with its key from this "
                        "platoon folder (onboard keys; ecdsa)")
    parser.add_argument("--keys", help="tag each sender's beacons with its key from this "
                        "key file (hmac)")
    parser.add_argument("--can-keys", help="send each sensor frame with its MAC frame, under "
                        "the keys of this file (SecOC-style)")
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    rng = random.Random(args.seed)
    session = open_session(ZenohConfig(connect=(args.v2v_connect,)))
    senders = [int(s) for s in args.senders.split(",")]
    publishers = {s: open_publisher(session, args.platoon, s) for s in senders}
    signers: dict[int, Any] = {s: None for s in senders}
    if args.pki:
        from pathlib import Path

        from onboard.runtime.pki import load_signers

        signers.update(load_signers(Path(args.pki), senders))
    elif args.keys:
        from onboard.runtime.beacon_wire import load_keys

        keys = load_keys(args.keys)
        signers.update({s: keys[s] for s in senders})
    bus = can.Bus(interface="zenoh", channel=args.channel, connect=[args.can_connect])
    codec = CanCodec()
    secoc = None
    if args.can_keys:
        from onboard.runtime.secoc import SecOc, load_secoc_keys

        secoc = SecOc(load_secoc_keys(args.can_keys), codec)

    def send(frame_id: int, data: bytes) -> None:
        bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        if secoc is not None:
            auth_id, auth = secoc.protect(frame_id, data)
            bus.send(can.Message(arbitration_id=auth_id, data=auth, is_extended_id=False))
    period_ns = 10_000_000
    start = time.monotonic_ns()
    k = 0
    try:
        while not stop.is_set() and (time.monotonic_ns() - start) / 1e9 < args.duration_s:
            wait = start + k * period_ns - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)
            now = time.time()
            for i, sender in enumerate(senders):
                position = 1000.0 + SPEED_MPS * k * 0.01 + 6.0 * (len(senders) - i)
                publishers[sender].put(encode_beacon(Beacon(sender, k + 1, now, position,
                                                            SPEED_MPS, 0.0), signers[sender]))
            radar = codec.encode(RADAR, {"gap": GAP_M + rng.gauss(0, 0.3),
                                            "rel_speed": rng.gauss(0, 0.3), "status": 0}, k)
            ego = codec.encode(EGO, {"speed": SPEED_MPS, "accel": 0.0}, k)
            # behind the predecessor (4 m long, front at +6 m) by the radar's gap
            here = codec.encode(POSITION, {"position": 1000.0 + SPEED_MPS * k * 0.01
                                           + 6.0 - 4.0 - GAP_M}, k)
            send(codec.ids.radar, radar)
            send(codec.ids.position, here)
            send(codec.ids.ego, ego)
            k += 1
    finally:
        bus.shutdown()
        for pub in publishers.values():
            pub.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
