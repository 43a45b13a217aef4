"""``onboard keys``: the platoon's authority, its vehicles' keys and certificates, and the
revocation list (onboard.runtime.pki).

    onboard keys init pki --platoon 1          # authority.pem, authority.key, revoked.pem
    onboard keys issue pki --vehicle 1 2 3 4   # vehicle-<v>.pem and vehicle-<v>.key each
    onboard keys issue pki --node router       # router.pem, router.key: TLS only
    onboard keys revoke pki --vehicle 2        # onto revoked.pem, signed again
    onboard keys show pki                      # every file: whose, valid when, revoked?
    onboard keys can pki/can-keys.toml         # the CAN bus's keys ([can] secoc_keys)

A vehicle gets its own ``vehicle-<v>.key`` and every ``.pem``; ``authority.key`` stays
with the authority (whoever issues, off the vehicles).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from onboard.runtime.cliutil import positive_float


def _id_type(what: str, low: int, high: int = 0xFFFF) -> Any:
    """An argparse type: an integer id in [low, high], refused naming ``what``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {what}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{what} {value} is not {low}-{high}")
        return value

    return parse


_vehicle_id = _id_type("vehicle id", 1)
_platoon_id = _id_type("platoon id", 0)


def add_parser(sub: Any) -> None:
    k = sub.add_parser("keys", help="make and inspect the platoon's certificates (ECDSA "
                       "P-256: an authority, a key and certificate per vehicle, a "
                       "revocation list)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ks = k.add_subparsers(dest="keys_command", required=True)
    init = ks.add_parser("init", help="a new authority in DIR, with an empty revocation list")
    init.add_argument("dir", type=Path, help="the platoon's folder (made if need be)")
    init.add_argument("--platoon", type=_platoon_id, default=1, help="its platoon id")
    init.add_argument("--days", type=positive_float, default=3650.0,
                      help="how long the authority's certificate is valid")
    init.add_argument("--force", action="store_true",
                      help="replace an authority already there (its certificates stop "
                      "verifying)")
    init.set_defaults(func=_init)
    issue = ks.add_parser("issue", help="a key and certificate for each vehicle named")
    issue.add_argument("dir", type=Path, help="the platoon's folder, with its authority")
    who = issue.add_mutually_exclusive_group(required=True)
    who.add_argument("--vehicle", type=_vehicle_id, nargs="+",
                     help="the vehicle ids (1-65535): each signs its beacons and opens its "
                     "zenoh sessions with its certificate")
    who.add_argument("--node", nargs="+", metavar="NAME",
                     help="nodes that are no vehicle (a router, a harness): TLS only, their "
                     "name the common name a router's ACL matches")
    issue.add_argument("--days", type=positive_float, default=365.0,
                       help="how long each certificate is valid (at most the authority's)")
    issue.add_argument("--host", action="append", default=None, metavar="NAME",
                       help="a DNS name or address it may serve TLS as (repeat; default "
                       "localhost and 127.0.0.1)")
    issue.set_defaults(func=_issue)
    revoke = ks.add_parser("revoke", help="every certificate of a vehicle onto the "
                           "revocation list")
    revoke.add_argument("dir", type=Path, help="the platoon's folder, with its authority")
    revoke.add_argument("--vehicle", type=_vehicle_id, nargs="+", required=True,
                        help="the vehicle ids whose certificates are revoked")
    revoke.set_defaults(func=_revoke)
    cankeys = ks.add_parser("can", help="fresh AES-128 keys for the CAN bus's authenticated "
                            "frames (RADAR, EGO, GUARD; [can] secoc_keys), owner-only")
    cankeys.add_argument("file", type=Path, help="the key file to write (refused if it exists)")
    cankeys.set_defaults(func=_can)
    show = ks.add_parser("show", help="what a certificate, key, revocation list or folder "
                         "holds")
    show.add_argument("path", type=Path, help="a .pem, .key or the platoon's folder")
    show.set_defaults(func=_show)


def _init(args: argparse.Namespace) -> int:
    from onboard.runtime import pki

    path = pki.init_authority(args.dir, args.platoon, args.days, args.force)
    print(f"onboard keys: authority of platoon {args.platoon} in {path} (its key "
          f"{args.dir / pki.AUTHORITY_KEY_FILE}, owner-only: keep it off the vehicles)")
    return 0


def _issue(args: argparse.Namespace) -> int:
    from onboard.runtime import pki

    hosts = args.host if args.host is not None else ("localhost", "127.0.0.1")
    for vehicle in args.vehicle or ():
        cert, key = pki.issue(args.dir, vehicle, args.days, hosts)
        print(f"onboard keys: vehicle {vehicle}: {cert} and {key} (owner-only)")
    for node in args.node or ():
        cert, key = pki.issue_node(args.dir, node, args.days, hosts)
        print(f"onboard keys: node {node} (TLS only): {cert} and {key} (owner-only)")
    return 0


def _revoke(args: argparse.Namespace) -> int:
    from onboard.runtime import pki

    for vehicle in args.vehicle:
        serials = pki.revoke(args.dir, vehicle)
        print(f"onboard keys: vehicle {vehicle}: revoked "
              f"{', '.join(f'{s:x}' for s in serials)} ({args.dir / pki.REVOCATION_FILE})")
    return 0


def _can(args: argparse.Namespace) -> int:
    from onboard.runtime.pki import PkiError
    from onboard.runtime.secoc import write_secoc_keys

    if args.file.exists():
        raise PkiError(f"{args.file} exists: every node of the bus holds these keys; remove it "
                       "first to make new ones")
    args.file.parent.mkdir(parents=True, exist_ok=True)
    write_secoc_keys(str(args.file))
    print(f"onboard keys: CAN keys for RADAR, EGO and GUARD in {args.file} (owner-only; every "
          "node of the vehicle's bus gets a copy)")
    return 0


def _show(args: argparse.Namespace) -> int:
    from onboard.runtime import pki

    for line in pki.describe(args.path):
        print(line)
    return 0
