"""What authenticating beacons costs: per beacon (sign, and decode with verification) for
each scheme, and the daemon's cycle under live loopback inputs (``onboard profile --auth``)
with and without it, interleaved so the machine's drift falls on every scheme alike.

    python bench/bench_auth.py [--cycles 3000] [--rounds 3] [--json] [--out FILE]

A daemon takes two beacons a cycle at the paper's 100 Hz (its predecessor's and the
leader's): the cycle pays two verifications, in ``drain_v2v``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SCHEMES = ("none", "hmac", "ecdsa")


def per_beacon(n: int = 4000, repeats: int = 5) -> dict[str, dict[str, float]]:
    """Median over ``repeats`` of the mean us per call, for each scheme, and for one
    SecOC-style CAN frame (its MAC frame made; held, paired and verified)."""
    import os

    from onboard.core.messages import Beacon
    from onboard.runtime.beacon_wire import decode_beacon, encode_beacon
    from onboard.runtime.pki import AUTHORITY_FILE, TrustStore, load_signers, make_platoon

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        make_platoon(folder, (2,))
        signer = load_signers(folder, (2,))[2]
        trust = TrustStore.load(folder / AUTHORITY_FILE, [folder])
    hmac_keys = {2: os.urandom(32)}
    beacon = Beacon(2, 1, time.time(), 1000.0, 25.0, 0.0)
    sign_with = {"none": None, "hmac": hmac_keys[2], "ecdsa": signer}
    verify_with = {"none": None, "hmac": hmac_keys, "ecdsa": trust}
    out: dict[str, dict[str, float]] = {}
    for scheme in SCHEMES:
        key, verifier = sign_with[scheme], verify_with[scheme]
        wire = encode_beacon(beacon, key)

        def mean_us(fn: Any) -> float:
            runs = []
            for _ in range(repeats):
                t0 = time.perf_counter_ns()
                for _ in range(n):
                    fn()
                runs.append((time.perf_counter_ns() - t0) / n / 1e3)
            return round(statistics.median(runs), 2)

        out[scheme] = {"bytes": len(wire),
                       "encode_us": mean_us(lambda k=key: encode_beacon(beacon, k)),
                       "decode_us": mean_us(lambda w=wire, v=verifier: decode_beacon(w, v))}
    # a CAN frame's MAC frame: made by its sender, paired and verified by its receiver
    from onboard.runtime.can_codec import RADAR, CanCodec
    from onboard.runtime.secoc import SecOc

    codec = CanCodec()
    can_keys = {n: os.urandom(16) for n in ("RADAR", "EGO", "GUARD")}
    tx, rx = SecOc(can_keys, codec), SecOc(can_keys, codec)
    rid = codec.ids.radar
    data = codec.encode(RADAR, {"gap": 2.0, "rel_speed": 0.0, "status": 0}, 0)

    def verify_one() -> None:
        auth = tx.protect(rid, data)
        rx.hold(rid, data)
        rx.check(*auth)

    t_protect = mean_us(lambda: tx.protect(rid, data))
    out["secoc_frame"] = {"bytes": 8, "encode_us": t_protect,
                          "decode_us": round(mean_us(verify_one) - t_protect, 2)}
    return out


def profile(scheme: str, cycles: int) -> dict[str, Any]:
    done = subprocess.run([sys.executable, "-m", "onboard", "profile", "--cycles", str(cycles),
                           "--json", "--auth", scheme], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    beacon = per_beacon()
    loops: dict[str, list[dict[str, Any]]] = {s: [] for s in SCHEMES}
    for r in range(args.rounds):
        for scheme in SCHEMES if r % 2 == 0 else SCHEMES[::-1]:
            print(f"round {r + 1}/{args.rounds}: onboard profile --auth {scheme} "
                  f"({args.cycles} cycles)", file=sys.stderr, flush=True)
            loops[scheme].append(profile(scheme, args.cycles))
    cycle = {}
    for scheme, runs in loops.items():
        cycle[scheme] = {
            "total_p50_us": round(statistics.median(x["total"]["p50_us"] for x in runs), 1),
            "total_p99_us": round(statistics.median(x["total"]["p99_us"] for x in runs), 1),
            "drain_v2v_p50_us": round(statistics.median(
                x["stages"]["drain_v2v"]["p50_us"] for x in runs), 1),
            "drain_v2v_p99_us": round(statistics.median(
                x["stages"]["drain_v2v"]["p99_us"] for x in runs), 1),
            "drain_can_p50_us": round(statistics.median(
                x["stages"]["drain_can"]["p50_us"] for x in runs), 1),
            "encode_send_p50_us": round(statistics.median(
                x["stages"]["encode_send"]["p50_us"] for x in runs), 1),
            "deadline_misses": sum(x["deadline_misses"] for x in runs),
            "rejects": sum(x["rejects"] for x in runs),
            "cpu_percent": round(statistics.median(x["cpu_percent"] for x in runs), 1)}
    result = {"per_beacon": beacon, "cycle": cycle, "cycles": args.cycles,
              "rounds": args.rounds}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print("per beacon (secoc_frame: per CAN frame, its MAC frame)   bytes  encode us  decode us")
    for scheme, row in beacon.items():
        print(f"  {scheme:12s}  {row['bytes']:5d}  {row['encode_us']:9.1f}  "
              f"{row['decode_us']:9.1f}")
    print("daemon cycle (median of rounds; none: counter-only CAN, else SecOC-style frames)")
    print("  scheme  total p50  total p99  drain_v2v p50  p99  drain_can p50  send p50  misses")
    for scheme, row in cycle.items():
        print(f"  {scheme:6s}  {row['total_p50_us']:9.1f}  {row['total_p99_us']:9.1f}  "
              f"{row['drain_v2v_p50_us']:13.1f}  {row['drain_v2v_p99_us']:5.1f}  "
              f"{row['drain_can_p50_us']:13.1f}  {row['encode_send_p50_us']:8.1f}  "
              f"{row['deadline_misses']:6d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
