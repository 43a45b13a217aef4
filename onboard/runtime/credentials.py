"""What a daemon verifies beacons with and signs its own messages with, from ``[auth]``:
certificates (``ecdsa``), a shared key file (``hmac``) or nothing (``none``)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.runtime.beacon_wire import KeyFileError, Verifier, load_keys
from onboard.runtime.daemon_config import AuthConfig, AuthScheme
from onboard.runtime.exclusive import ClaimAuth, HmacClaims, SignedClaims
from onboard.runtime.pki import REVOCATION_FILE, PkiError, Signer, TrustStore

log = logging.getLogger(__name__)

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
    # ecdsa: the trust store built again from the same files (a revocation list changed)
    reload: Callable[[], TrustStore] | None = None
    revocation: str = ""  # the revocation list it reads, where there is one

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

    def reload() -> TrustStore:
        return TrustStore.load(authority, paths, revocation or None, platoon_id)

    return Credentials(auth.scheme, trust, SignedClaims(signer, trust), signer, trust,
                       f"beacons signed (ECDSA P-256) under the authority {authority}, "
                       f"{n} certificates of {len(trust.members)} vehicles believed"
                       + (f", {len(trust.skipped)} not" if trust.skipped else "")
                       + (f", revocation list {revocation}" if revocation else ""),
                       reload, revocation)


class RevocationWatch:
    """Reads the revocation list again when it changes (a thread, once a second): the trust
    store is rebuilt off the loop and handed to ``apply`` whole (one reference swapped), so
    a member revoked while the daemon runs is refused from its next beacon on. A list that
    cannot be read keeps the store it had, said in the log."""

    def __init__(self, path: str, reload: Callable[[], TrustStore],
                 apply: Callable[[TrustStore], None], interval_s: float = 1.0) -> None:
        self.path, self._reload, self._apply = Path(path), reload, apply
        self.interval_s = interval_s
        self.reloads = 0
        self._stop = threading.Event()
        self._mtime = self._stat()
        self._thread = threading.Thread(target=self._run, name="revocation-watch",
                                        daemon=True)
        self._thread.start()

    def _stat(self) -> tuple[float, int] | None:
        try:
            st = self.path.stat()
        except OSError:
            return None
        return st.st_mtime, st.st_size

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            now = self._stat()
            if now == self._mtime:
                continue
            self._mtime = now
            try:
                trust = self._reload()
            except KeyFileError as err:
                log.warning("revocation list %s changed but cannot be used (%s); the "
                            "certificates believed so far stay", self.path, err)
                continue
            self._apply(trust)
            self.reloads += 1
            log.warning("revocation list %s read again: %d serials revoked; believed now: "
                        "vehicles %s", self.path, len(trust.revoked), sorted(trust.members))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

