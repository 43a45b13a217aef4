"""What a daemon verifies beacons with and signs its own messages with, from ``[auth]``:
certificates (``ecdsa``), a shared key file (``hmac``) or nothing (``none``)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.runtime.beacon_wire import KeyFileError, Verifier, load_keys
from onboard.runtime.daemon_config import AuthConfig, AuthScheme
from onboard.runtime.exclusive import ClaimAuth, HmacClaims, SignedClaims
from onboard.runtime.pki import REVOCATION_FILE, PkiError, Signer, TrustStore

# GUARD_STATUS's beacon_auth, as the DBC's value table names them
STATUS_VALUES = {AuthScheme.NONE: 0, AuthScheme.HMAC: 1, AuthScheme.ECDSA: 2}


@dataclass(frozen=True)
class Credentials:
    scheme: AuthScheme
    verifier: Verifier  # what decode_beacon checks every beacon with
    claims: ClaimAuth | None  # how this daemon's claim token is signed and others' checked
    signer: Signer | None  # this vehicle's own key (ecdsa)
    trust: TrustStore | None
    summary: str  # one line for the log and ``onboard config``

    @property
    def status_value(self) -> int:
        return STATUS_VALUES[self.scheme]


def load_credentials(auth: AuthConfig, platoon_id: int, vehicle_id: int,
                     heard: Iterable[int]) -> Credentials:
    """The files ``auth`` names, checked as the daemon needs them: every sender heard has
    a key or a believed certificate; this vehicle's key is its certificate's, of this
    vehicle and platoon. KeyFileError (PkiError), one line, otherwise."""
    auth.check_complete()
    heard = sorted(set(heard))
    if auth.scheme == AuthScheme.NONE:
        return Credentials(auth.scheme, None, None, None, None,
                           "beacons NOT authenticated ([auth] scheme = \"none\")")
    if auth.scheme == AuthScheme.HMAC:
        keys = load_keys(auth.beacon_keys)
        missing = [s for s in heard if s not in keys]
        if missing:
            raise KeyFileError(f"beacon keys {auth.beacon_keys}: no key for senders "
                               f"{missing}, whom vehicle {vehicle_id} hears")
        own = keys.get(vehicle_id)
        return Credentials(auth.scheme, keys, None if own is None else HmacClaims(own), None,
                           None, f"beacons authenticated by HMAC tags ({auth.beacon_keys}, "
                           f"{len(keys)} senders)")
    authority = Path(auth.authority)
    certificates: list[Any] = list(auth.certificates) or [authority.parent]
    revocation = auth.revocation or (str(authority.with_name(REVOCATION_FILE))
                                     if authority.with_name(REVOCATION_FILE).exists() else "")
    missing_files = [p for p in (auth.authority, auth.certificate, auth.private_key)
                     if not Path(p).exists()]
    if missing_files:
        folder = authority.parent
        raise PkiError(f"{', '.join(missing_files)}: no such file; make the platoon's "
                       f"certificates with onboard keys init {folder} --platoon {platoon_id} "
                       f"and onboard keys issue {folder} --vehicle {vehicle_id} ..., or say "
                       '[auth] scheme = "none"')
    signer = Signer.load(auth.private_key, auth.certificate, authority)
    if signer.vehicle_id != vehicle_id or signer.platoon_id != platoon_id:
        raise PkiError(f"certificate {auth.certificate} is vehicle {signer.vehicle_id} of "
                       f"platoon {signer.platoon_id}'s; this daemon is vehicle {vehicle_id} "
                       f"of platoon {platoon_id}")
    paths = [*certificates, auth.certificate]
    trust = TrustStore.load(authority, paths, revocation or None, platoon_id)
    if trust.member(vehicle_id, signer.hashed_id) is None:
        raise PkiError(f"certificate {auth.certificate}: revoked or not valid now")
    missing = [s for s in heard if s not in trust.members]
    if missing:
        why = "; ".join(trust.skipped) or "none in " + ", ".join(map(str, certificates))
        raise PkiError(f"no certificate believed for senders {missing}, whom vehicle "
                       f"{vehicle_id} hears ({why})")
    n = sum(len(m) for m in trust.members.values())
    return Credentials(auth.scheme, trust, SignedClaims(signer, trust), signer, trust,
                       f"beacons signed (ECDSA P-256) under the authority {authority}, "
                       f"{n} certificates of {len(trust.members)} vehicles believed"
                       + (f", {len(trust.skipped)} not" if trust.skipped else "")
                       + (f", revocation list {revocation}" if revocation else ""))

