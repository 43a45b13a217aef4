"""``platoon-attack``: falsify the live beacons of one V2V link, attaching and detaching at will.

    platoon-attack --connect tcp/127.0.0.1:7447 --link 2->3 boiling-frog --onset-m 486

It joins the run's zenoh network, declares its liveliness token on the link (the radio
medium then hands it the link's genuine beacons and stops delivering them), and publishes
what the receiver gets instead. Stopping it (Ctrl-C, SIGTERM, or killing it) removes the
token, and the medium restores the genuine stream. It prints what it does as it goes.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from typing import Any

from onboard.core.config import DetectorRates
from onboard.core.payoffs import PayoffConfig
from onboard.runtime.beacon_wire import (
    BeaconFormatError,
    KeyFileError,
    decode_beacon,
    encode_beacon,
    load_keys,
)
from onboard.runtime.cliutil import (
    ArgumentParser,
    finite_float,
    int_at_least,
    non_negative_float,
    positive_float,
    probability,
)
from onboard.runtime.signals import stop_on_signals
from onboard.runtime.zenoh_config import (
    ZenohConfig,
    ZenohConfigError,
    free_loopback_port,
    open_session,
)
from sim_harness.attack.catalog import CATALOG, parse_params
from sim_harness.attack.strategy import KMH, AttackKind
from sim_harness.live.falsify import Falsification, Falsifier, FalsifierConfig
from sim_harness.live.radio import air_key, injector_key, parse_link, rx_key, tap_key

SILENCE_REPORT_S = 3.0  # how often to say that no beacon of the link has come yet


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="platoon-attack", description=__doc__)
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="zenoh endpoint of the run (the harness or a router), repeatable")
    p.add_argument("--mode", choices=("peer", "client"), default="peer",
                   help="peer (default) or client of a router")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="as a peer, listen here (default: a free port on 127.0.0.1) so the "
                   "receivers' sessions can reach it directly")
    p.add_argument("--zenoh-config", metavar="FILE", help="json5 session config (credentials)")
    p.add_argument("--connect-timeout-s", type=positive_float, default=5.0, metavar="S",
                   help="give up unless the run answers within this long (default 5)")
    p.add_argument("--keys", metavar="FILE",
                   help="beacon keys (an insider of an hmac platoon): tag what it sends as "
                   "the sender would; without, its beacons carry no valid tag")
    p.add_argument("--certs", metavar="DIR",
                   help="the platoon's folder (an insider of an ecdsa platoon): sign what it "
                   "sends with the sender's own key, vehicle-<sender>.key, and certificate; "
                   "without, its beacons carry no valid signature")
    p.add_argument("--platoon", type=int_at_least(0), default=1, help="the platoon's id")
    p.add_argument("--link", default="2->3", help="SENDER->RECEIVER (default 2->3, the "
                   "paper's; 2:3 is read too)")
    p.add_argument("--duration-s", type=positive_float,
                   help="detach after this long (default: never)")
    p.add_argument("--seed", type=int_at_least(0), default=0,
                   help="of its random choices (drop, the intelligent attacker's P(a) draws)")
    p.add_argument("--quiet", action="store_true", help="only the attach, onset and exit lines")
    p.add_argument("--vehicle-length-m", type=positive_float, default=4.0,
                   help="of the sender, for the gap the intelligent attacker estimates")
    sub = p.add_subparsers(dest="attack", required=True, metavar="ATTACK")

    def onset(q: argparse.ArgumentParser) -> None:
        q.add_argument("--onset-s", type=non_negative_float,
                       help="start this long after attaching")
        q.add_argument("--onset-position-m", type=finite_float, dest="onset_m",
                       metavar="M", help="start when the receiver's route position (its "
                       "beaconed position) reaches this; platoon-sim's --onset-m is metres "
                       "driven instead (with neither: at once)")

    q = sub.add_parser("boiling-frog", help="eq. 1: a speed offset growing gamma*Vmax a beacon")
    q.add_argument("--gamma", type=positive_float, default=0.001,
                   help="eq. 1: the offset grows by gamma * Vmax a beacon")
    q.add_argument("--vmax-kmh", type=positive_float, default=10.0,
                   help="eq. 1: the cap of the offset, km/h")
    q.add_argument("--strategy", choices=("greedy", "intelligent"), default="greedy",
                   help="greedy attacks every beacon; intelligent with the game's P(a)")
    q.add_argument("--alpha-m", type=finite_float, default=30.0,
                   help="the defender's am the intelligent attacker assumes")
    q.add_argument("--tpr", type=probability, default=DetectorRates().tpr,
                   help="the detector recall the intelligent attacker assumes")
    q.add_argument("--fpr", type=probability, default=DetectorRates().fpr,
                   help="the detector false-alarm rate the intelligent attacker assumes")
    onset(q)
    q = sub.add_parser("offset", help="a constant speed offset")
    q.add_argument("--speed-mps", type=finite_float, default=2.0,
                   help="added to the speed field, m/s")
    onset(q)
    q = sub.add_parser("accel", help="a constant offset on the acceleration field")
    q.add_argument("--accel-mps2", type=finite_float, default=1.0,
                   help="added to the acceleration field, m/s^2")
    onset(q)
    q = sub.add_parser("position", help="a constant shift of the position field")
    q.add_argument("--shift-m", type=finite_float, default=-3.0,
                   help="added to the position field, m")
    onset(q)
    q = sub.add_parser("replay", help="deliver the genuine beacons of DELAY seconds ago")
    q.add_argument("--delay-s", type=positive_float, default=1.0,
                   help="how old the replayed genuine beacons are, s")
    onset(q)
    q = sub.add_parser("suppress", help="deliver nothing (jamming)")
    onset(q)
    q = sub.add_parser("drop", help="lose each beacon with probability P (a bad channel)")
    q.add_argument("--p", type=probability, default=0.3,
                   help="probability that a beacon is lost")
    onset(q)
    q = sub.add_parser("burst", help="deliver nothing for BURST s out of every PERIOD s")
    q.add_argument("--burst-s", type=positive_float, default=0.5,
                   help="how long each loss lasts, s")
    q.add_argument("--period-s", type=positive_float, default=3.0,
                   help="a burst every this long, s")
    onset(q)
    for spec in CATALOG.values():  # the threat catalog, by its names (platoon-sim attacks)
        q = sub.add_parser(spec.name, help=f"[{spec.family.value}] {spec.summary}")
        q.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                       help="a parameter: " + (", ".join(
                           f"{x.name} (default {x.default})" for x in spec.params) or
                           "it takes none"))
        q.add_argument("--strategy", choices=("greedy", "intelligent"), default="greedy",
                       help="greedy attacks every beacon; intelligent with the game's P(a)")
        onset(q)
    return p


def config_from_args(args: argparse.Namespace) -> FalsifierConfig:
    if args.attack in CATALOG:
        return FalsifierConfig(kind=Falsification.CATALOG, threat=args.attack,
                               threat_params=tuple(sorted(parse_params(args.param).items())),
                               strategy=AttackKind(args.strategy), onset_s=args.onset_s,
                               onset_m=args.onset_m, seed=args.seed,
                               vehicle_length_m=args.vehicle_length_m)
    cfg = FalsifierConfig(kind=Falsification(args.attack), onset_s=args.onset_s,
                          onset_m=args.onset_m, vehicle_length_m=args.vehicle_length_m,
                          seed=args.seed)
    if cfg.kind is Falsification.BOILING_FROG:
        cfg = replace(cfg, gamma=args.gamma, vmax_mps=args.vmax_kmh * KMH,
                      strategy=AttackKind(args.strategy),
                      payoffs=PayoffConfig(alpha_m=args.alpha_m),
                      rates=DetectorRates(args.tpr, args.fpr))
    elif cfg.kind is Falsification.OFFSET:
        cfg = replace(cfg, speed_offset_mps=args.speed_mps)
    elif cfg.kind is Falsification.ACCEL:
        cfg = replace(cfg, accel_offset_mps2=args.accel_mps2)
    elif cfg.kind is Falsification.POSITION:
        cfg = replace(cfg, position_shift_m=args.shift_m)
    elif cfg.kind is Falsification.REPLAY:
        cfg = replace(cfg, replay_delay_s=args.delay_s)
    elif cfg.kind is Falsification.DROP:
        cfg = replace(cfg, loss_p=args.p)
    elif cfg.kind is Falsification.BURST:
        cfg = replace(cfg, burst_s=args.burst_s, period_s=args.period_s)
    return cfg


class Injector:
    """The I/O around one Falsifier: tap in, rx out, the token, progress lines."""

    def __init__(self, session: Any, platoon: int, link: tuple[int, int],
                 cfg: FalsifierConfig, say: Any = print,
                 keys: dict[int, Any] | None = None) -> None:
        """``keys``: the sender's HMAC key or Signer by id (an insider), or None."""
        import zenoh

        self.sender, self.receiver = link
        self.keys = keys
        self.say = say
        self.falsifier = Falsifier(cfg, time.time(), receiver_id=self.receiver)
        self.malformed = 0
        self.on_first_beacon: Any = None
        self._out = session.declare_publisher(rx_key(platoon, self.receiver, self.sender))
        self._tap = session.declare_subscriber(tap_key(platoon, *link),
                                               zenoh.handlers.RingChannel(256))
        # the receiver's own beacons (its position), or every vehicle's for the attacks
        # that replay the others' or place ghosts by them
        heard = f"platoon/{platoon}/air/*" if cfg.needs_the_air else air_key(platoon,
                                                                             self.receiver)
        self._air = (session.declare_subscriber(heard, zenoh.handlers.RingChannel(64))
                     if cfg.needs_receiver_position else None)
        # declared last: the medium diverts the link only once we can take its beacons
        self._token = session.liveliness().declare_token(injector_key(platoon, *link))

    def pump(self) -> int:
        """Everything waiting on the tap, falsified and sent on; how many beacons."""
        if self._air is not None:
            while (sample := self._air.try_recv()) is not None:
                try:
                    heard = decode_beacon(sample.payload.to_bytes())
                except BeaconFormatError:
                    self.malformed += 1
                    continue
                if heard.sender_id != self.sender:
                    self.falsifier.hear(heard)
        n = 0
        key = None if self.keys is None else self.keys.get(self.sender)
        while (sample := self._tap.try_recv()) is not None:
            try:
                genuine = decode_beacon(sample.payload.to_bytes())  # read, not verified
            except BeaconFormatError:
                self.malformed += 1
                continue
            was_started = self.falsifier.status.onset_s is not None
            if not self.falsifier.status.seen and self.on_first_beacon is not None:
                self.on_first_beacon()  # attached: the link's beacons come through us
            for out in self.falsifier.transform(genuine, time.time()):
                # a pseudonym of its own has no key: under [auth] the daemon refuses it
                self._out.put(encode_beacon(out, key if out.sender_id == self.sender
                                            else None))
            if not was_started and self.falsifier.status.onset_s is not None:
                where = self.falsifier.status.onset_receiver_m
                self.say(f"platoon-attack: onset on {self.sender}->{self.receiver}"
                         + ("" if where is None else f", receiver at {where:.1f} m")
                         + f", wall clock {self.falsifier.status.onset_s:.3f}")
            n += 1
        return n

    def detach(self) -> None:
        self._token.undeclare()  # first: the medium stops handing us the link
        for entity in (self._tap, self._air, self._out):
            if entity is not None:
                entity.undeclare()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        link = parse_link(args.link)
        cfg = config_from_args(args)
        keys: dict[int, Any] | None = None
        if args.keys is not None:
            keys = load_keys(args.keys)
        elif args.certs is not None:
            from pathlib import Path

            from onboard.runtime.pki import load_signers

            keys = load_signers(Path(args.certs), (link[0],))
        listen = tuple(args.listen or ())
        if args.mode == "peer" and not listen:
            listen = (f"tcp/127.0.0.1:{free_loopback_port()}",)
        session = open_session(ZenohConfig(mode=args.mode, connect=tuple(args.connect),
                                           listen=listen, config_file=args.zenoh_config or "",
                                           connect_timeout_s=args.connect_timeout_s))
    except ZenohConfigError as err:
        print(f"platoon-attack: cannot join the run at {', '.join(args.connect)}: {err}",
              file=sys.stderr)
        return 2
    except (ValueError, KeyFileError) as err:
        print(f"platoon-attack: {err}", file=sys.stderr)
        return 2
    stop = stop_on_signals()

    def say(line: str) -> None:
        print(line, flush=True)

    injector = Injector(session, args.platoon, link, cfg, say, keys)
    what = (f"{cfg.threat or cfg.kind.value}"
            + (f", {cfg.strategy.value}" if cfg.kind is Falsification.BOILING_FROG else "")
            + (", signing as the sender" if keys else ""))
    started = time.monotonic()
    next_report = started + 1.0
    next_silence = started + SILENCE_REPORT_S
    injector.on_first_beacon = lambda: say(
        f"platoon-attack: attached to {link[0]}->{link[1]} ({what})")
    try:
        while not stop.is_set():
            injector.pump()
            now = time.monotonic()
            attached = injector.falsifier.status.seen > 0
            if not attached and now >= next_silence:
                say(f"platoon-attack: no beacons heard on {link[0]}->{link[1]} yet after "
                    f"{now - started:.0f} s (is the run driving, and is the link one of its "
                    "followers and its predecessor or leader?)")
                next_silence = now + SILENCE_REPORT_S
            if args.duration_s is not None and now - started >= args.duration_s:
                break
            if now >= next_report and not args.quiet:
                st = injector.falsifier.status
                if st.onset_s is not None:
                    say(f"platoon-attack: offset {st.offset_mps:+.2f} m/s, "
                        f"{st.falsified} falsified, {st.suppressed} suppressed, "
                        f"{st.seen} seen")
                next_report = now + 1.0
            time.sleep(0.001)
    finally:
        injector.detach()
        session.close()
    st = injector.falsifier.status
    say(f"platoon-attack: detached from {link[0]}->{link[1]}: {st.seen} beacons seen, "
        f"{st.falsified} falsified, {st.suppressed} suppressed, {injector.malformed} malformed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
