"""Per-sender signatures with certificates, as IEEE 1609.2 / ETSI TS 103 097 have them, in
X.509's clothes (what ``cryptography``, zenoh's TLS and every PKI tool read):

* a platoon **authority** (its own ECDSA P-256 key, a self-signed CA certificate naming
  ``urn:platoon-guard:platoon:<p>:authority``) signs each vehicle's public key into a
  **certificate**: its vehicle id and platoon (``urn:platoon-guard:platoon:<p>:vehicle:<v>``
  in the subject alternative name, ``vehicle-<v>`` as the common name a zenoh router's
  access control matches), a validity period, and the application it may sign for (the
  extended key usage :data:`BEACON_SIGNING`, where 1609.2 has a PSID: this project holds no
  registered one; TLS client and server use beside it, so the same certificate opens the
  vehicle's zenoh sessions);
* each vehicle holds only its own private key (0600, refused otherwise, as ssh refuses);
  receivers hold the authority's certificate and the members' certificates (public), which
  they check against it, and never a key that could sign;
* a **revocation list** (an X.509 CRL the authority signs) names certificates no longer
  believed; a receiver reads it when it starts;
* a signer is named in a message by its certificate's HashedId8 (1609.2: the low-order
  eight bytes of the SHA-256 of the certificate), so a vehicle may hold a new certificate
  beside an old one while both are valid.

The folder ``onboard keys init`` makes: ``authority.pem`` (everyone's), ``authority.key``
(the authority's only: keep it off the vehicles), ``revoked.pem``; ``onboard keys issue``
adds ``vehicle-<v>.pem`` and ``vehicle-<v>.key``.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.utils import (
    decode_dss_signature,
    encode_dss_signature,
)

from onboard.runtime.beacon_wire import MAX_SENDER_ID
from onboard.runtime.secrets import KeyFileError, read_owner_only, write_owner_only

# the platoon beacon service, an extended key usage under the UUID arc (ITU-T X.667: any
# UUID is an OID of its own, 2.25.<uuid as an integer>, no registration needed)
BEACON_SIGNING_OID = "2.25.258907730145741277714507144084143676243"
AUTHORITY_FILE, AUTHORITY_KEY_FILE, REVOCATION_FILE = ("authority.pem", "authority.key",
                                                       "revoked.pem")
_URN = re.compile(r"urn:platoon-guard:platoon:(\d{1,5}):(?:vehicle:(\d{1,5})|authority)")
HASHED_ID_BYTES, SIGNATURE_BYTES = 8, 64


class PkiError(KeyFileError):
    """A certificate, key or revocation list that cannot be used; one line naming it."""


def vehicle_urn(platoon_id: int, vehicle_id: int) -> str:
    return f"urn:platoon-guard:platoon:{platoon_id}:vehicle:{vehicle_id}"


def authority_urn(platoon_id: int) -> str:
    return f"urn:platoon-guard:platoon:{platoon_id}:authority"


def common_name(vehicle_id: int) -> str:
    """The subject's common name: what a zenoh router's ACL matches (cert_common_names)."""
    return f"vehicle-{vehicle_id}"


def certificate_file(vehicle_id: int) -> str:
    return f"vehicle-{vehicle_id}.pem"


def key_file(vehicle_id: int) -> str:
    return f"vehicle-{vehicle_id}.key"


def hashed_id8(der: bytes) -> bytes:
    """1609.2's HashedId8: the low-order eight bytes of the SHA-256 of the certificate."""
    return hashlib.sha256(der).digest()[-HASHED_ID_BYTES:]


# ----------------------------------------------------------------------------- files


def _x509() -> Any:
    from cryptography import x509

    return x509


def write_private(path: Path, data: bytes) -> None:
    """Owner-only, atomically (onboard.runtime.secrets)."""
    write_owner_only(path, data)


def write_public(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise PkiError(f"{what} {path}: {err.strerror or err}") from None


def load_private_key(path: Path | str) -> Any:
    """An ECDSA P-256 private key in PEM (PKCS#8, unencrypted), readable by its owner
    only."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    path = Path(path)
    try:
        data = read_owner_only(path, "private key")
    except KeyFileError as err:
        raise PkiError(str(err)) from None
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as err:
        raise PkiError(f"private key {path}: not an unencrypted PEM private key ({err})"
                       ) from None
    if not (isinstance(key, ec.EllipticCurvePrivateKey) and key.curve.name == "secp256r1"):
        raise PkiError(f"private key {path}: not an ECDSA P-256 key")
    return key


def load_certificate(path: Path | str) -> Any:
    path = Path(path)
    try:
        return _x509().load_pem_x509_certificate(_read(path, "certificate"))
    except ValueError as err:
        raise PkiError(f"certificate {path}: not a PEM certificate ({err})") from None


def _identity(cert: Any) -> tuple[int, int | None]:
    """(platoon, vehicle or None for the authority) from the certificate's URN."""
    x509 = _x509()
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        uris = san.get_values_for_type(x509.UniformResourceIdentifier)
    except x509.ExtensionNotFound:
        uris = []
    for uri in uris:
        m = _URN.fullmatch(uri)
        if m:
            return int(m[1]), None if m[2] is None else int(m[2])
    raise ValueError("names no urn:platoon-guard:platoon:<p>:vehicle:<v> (or :authority)")


# ----------------------------------------------------------------------------- the authority


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def init_authority(folder: Path, platoon_id: int, days: float = 3650.0,
                   force: bool = False) -> Path:
    """A new authority for ``platoon_id`` in ``folder`` with an empty revocation list.
    Refuses to replace one (every certificate it issued would stop verifying) unless
    ``force``."""
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    x509 = _x509()
    if not 0 <= platoon_id <= 0xFFFF:
        raise PkiError(f"platoon id {platoon_id} is not one of the wire's (0-65535)")
    folder.mkdir(parents=True, exist_ok=True)
    cert_path = folder / AUTHORITY_FILE
    if cert_path.exists() and not force:
        raise PkiError(f"{cert_path} exists: an authority is there (--force replaces it, and "
                       "every certificate it issued stops verifying)")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"platoon-{platoon_id}-authority")])
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectAlternativeName([
                x509.UniformResourceIdentifier(authority_urn(platoon_id))]), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    write_private(folder / AUTHORITY_KEY_FILE, key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    _write_crl(folder, cert, key, [])
    return cert_path


def authority_platoon(cert: Any, path: Path | str) -> int:
    """The platoon an authority's certificate names; a PkiError naming ``path`` where it
    names none, or is a vehicle's."""
    try:
        platoon, vehicle = _identity(cert)
    except ValueError as err:
        raise PkiError(f"authority {path}: {err}") from None
    if vehicle is not None:
        raise PkiError(f"{path} is vehicle {vehicle}'s certificate, not an authority's")
    return platoon


def _authority(folder: Path) -> tuple[Any, Any, int]:
    cert = load_certificate(folder / AUTHORITY_FILE)
    key = load_private_key(folder / AUTHORITY_KEY_FILE)
    return cert, key, authority_platoon(cert, folder / AUTHORITY_FILE)


_NODE = re.compile(r"[a-z][a-z0-9-]{0,62}")


def issue(folder: Path, vehicle_id: int, days: float = 365.0,
          hosts: Iterable[str] = ("localhost", "127.0.0.1")) -> tuple[Path, Path]:
    """A new key pair for ``vehicle_id`` and its certificate, signed by the authority in
    ``folder``. ``hosts``: the DNS names and addresses it may serve TLS as (zenoh's
    listeners check them)."""
    if not 1 <= vehicle_id <= MAX_SENDER_ID:
        raise PkiError(f"vehicle id {vehicle_id} is not one of the wire's senders "
                       f"(1-{MAX_SENDER_ID})")
    return _issue(folder, vehicle_id, common_name(vehicle_id), days, hosts)


def issue_node(folder: Path, name: str, days: float = 365.0,
               hosts: Iterable[str] = ("localhost", "127.0.0.1")) -> tuple[Path, Path]:
    """A TLS certificate for a node of the network that is no vehicle (a router, a
    harness, a viewer): ``name`` is its common name and its files' name. It may open and
    serve zenoh sessions, and signs no beacon (no beacon-signing usage, no vehicle URN)."""
    if not _NODE.fullmatch(name) or name.startswith("vehicle-") or name in (
            "authority", "revoked"):
        raise PkiError(f"node name {name!r}: lower-case letters, digits and '-', not "
                       "vehicle-N, authority or revoked")
    return _issue(folder, None, name, days, hosts)


def _issue(folder: Path, vehicle_id: int | None, name: str, days: float,
           hosts: Iterable[str]) -> tuple[Path, Path]:
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    x509 = _x509()
    ca, ca_key, platoon = _authority(folder)
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[Any] = ([] if vehicle_id is None else
                        [x509.UniformResourceIdentifier(vehicle_urn(platoon, vehicle_id))])
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]
    if vehicle_id is not None:
        usages.insert(0, x509.ObjectIdentifier(BEACON_SIGNING_OID))
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    now = _now()
    not_after = min(now + datetime.timedelta(days=days), ca.not_valid_after_utc)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name),
                                     x509.NameAttribute(NameOID.ORGANIZATION_NAME,
                                                        f"platoon-{platoon}")]))
            .issuer_name(ca.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    cert_path, key_path = folder / f"{name}.pem", folder / f"{name}.key"
    write_private(key_path, key.private_bytes(serialization.Encoding.PEM,
                                              serialization.PrivateFormat.PKCS8,
                                              serialization.NoEncryption()))
    write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def make_platoon(folder: Path, vehicles: Iterable[int], platoon_id: int = 1,
                 days: float = 30.0) -> Path:
    """An authority and a key and certificate for each of ``vehicles`` in ``folder``, in
    one go (rigs, profiles and tests make a throwaway platoon so); the authority's file."""
    path = init_authority(folder, platoon_id, days)
    for vehicle in vehicles:
        issue(folder, vehicle, days)
    return path


def auth_files(folder: Path, vehicle_id: int) -> dict[str, str]:
    """``[auth]``'s ecdsa keys for ``vehicle_id`` of the platoon in ``folder``."""
    return {"authority": str(folder / AUTHORITY_FILE),
            "certificate": str(folder / certificate_file(vehicle_id)),
            "private_key": str(folder / key_file(vehicle_id))}


def load_signers(folder: Path, vehicles: Iterable[int]) -> dict[int, Signer]:
    """The signers of ``vehicles`` from a platoon's folder (what a rig that plays them
    signs with)."""
    authority = folder / AUTHORITY_FILE
    return {v: Signer.load(folder / key_file(v), folder / certificate_file(v), authority)
            for v in vehicles}


def _write_crl(folder: Path, ca: Any, ca_key: Any, serials: Iterable[int]) -> Path:
    from cryptography.hazmat.primitives import hashes, serialization

    x509 = _x509()
    now = _now()
    builder = (x509.CertificateRevocationListBuilder().issuer_name(ca.subject)
               .last_update(now).next_update(now + datetime.timedelta(days=30)))
    for serial in sorted(set(serials)):
        builder = builder.add_revoked_certificate(
            x509.RevokedCertificateBuilder().serial_number(serial).revocation_date(now)
            .build())
    crl = builder.sign(ca_key, hashes.SHA256())
    path = folder / REVOCATION_FILE
    write_public(path, crl.public_bytes(serialization.Encoding.PEM))
    return path


def revoke(folder: Path, vehicle_id: int) -> list[int]:
    """Every certificate of ``vehicle_id`` in ``folder`` onto the revocation list (the
    authority signs it again); the serials revoked."""
    ca, ca_key, _ = _authority(folder)
    crl = load_revocation(folder / REVOCATION_FILE, ca)
    found = []
    for path in sorted(folder.glob("*.pem")):
        if path.name in (AUTHORITY_FILE, REVOCATION_FILE):
            continue
        cert = load_certificate(path)
        try:
            _, vehicle = _identity(cert)
        except ValueError:
            continue
        if vehicle == vehicle_id:
            found.append(cert.serial_number)
    if not found:
        raise PkiError(f"{folder}: no certificate of vehicle {vehicle_id} to revoke")
    _write_crl(folder, ca, ca_key, crl | set(found))
    return found


def load_revocation(path: Path | str, authority: Any) -> set[int]:
    """The revoked serials; the list must be the authority's, signed by it."""
    path = Path(path)
    x509 = _x509()
    try:
        crl = x509.load_pem_x509_crl(_read(path, "revocation list"))
    except ValueError as err:
        raise PkiError(f"revocation list {path}: not a PEM CRL ({err})") from None
    if crl.issuer != authority.subject or not crl.is_signature_valid(authority.public_key()):
        raise PkiError(f"revocation list {path}: not signed by the authority")
    return {r.serial_number for r in crl}


# ----------------------------------------------------------------------------- trust


@dataclass(frozen=True, slots=True)
class Member:
    """A vehicle's certificate as a receiver believes it."""

    vehicle_id: int
    public_key: Any
    hashed_id: bytes
    not_before_s: float
    not_after_s: float
    serial: int
    path: str


def _check_issued(cert: Any, authority: Any, path: Path) -> tuple[int, int]:
    """(platoon, vehicle) of a vehicle certificate the authority signed for beacons."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric import ec

    x509 = _x509()
    try:
        cert.verify_directly_issued_by(authority)
    except (ValueError, TypeError, InvalidSignature) as err:
        why = str(err) or "its signature does not verify"
        raise PkiError(f"certificate {path}: not issued by the authority ({why})") from None
    key = cert.public_key()
    if not (isinstance(key, ec.EllipticCurvePublicKey) and key.curve.name == "secp256r1"):
        raise PkiError(f"certificate {path}: its key is not ECDSA P-256")
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    except x509.ExtensionNotFound:
        eku = []
    if x509.ObjectIdentifier(BEACON_SIGNING_OID) not in eku:
        raise PkiError(f"certificate {path}: not issued for platoon beacons (its extended "
                       f"key usage lacks {BEACON_SIGNING_OID})")
    try:
        platoon, vehicle = _identity(cert)
    except ValueError as err:
        raise PkiError(f"certificate {path}: {err}") from None
    if vehicle is None:
        raise PkiError(f"certificate {path} is an authority's, not a vehicle's")
    return platoon, vehicle


def _is_vehicles(cert: Any) -> bool:
    try:
        return _identity(cert)[1] is not None
    except ValueError:
        return False


class TrustStore:
    """What a receiver believes: the authority, and the members' certificates it issued
    that are neither revoked nor expired."""

    def __init__(self, authority: Any, platoon_id: int, members: dict[int, list[Member]],
                 revoked: set[int], skipped: list[str],
                 not_believed: dict[tuple[int, bytes], str] | None = None) -> None:
        self.authority = authority
        self._not_believed = not_believed or {}
        self.platoon_id = platoon_id
        self.members = members
        self.revoked = revoked
        self.skipped = skipped  # certificates not believed, with why (for the log)
        self._by_id = {(m.vehicle_id, m.hashed_id): m for ms in members.values() for m in ms}

    @classmethod
    def load(cls, authority: Path | str, certificates: Iterable[Path | str],
             revocation: Path | str | None = None, platoon_id: int | None = None,
             now_s: float | None = None) -> TrustStore:
        """``certificates``: files, or folders whose ``*.pem`` are read (the authority's
        and the revocation list skipped). A certificate the authority did not issue is an
        error; one revoked or outside its validity now is skipped (``skipped`` says
        which), so an old certificate left in a folder does not stop a daemon."""
        import time

        ca = load_certificate(authority)
        platoon = authority_platoon(ca, authority)
        if platoon_id is not None and platoon != platoon_id:
            raise PkiError(f"authority {authority} is platoon {platoon}'s, not platoon "
                           f"{platoon_id}'s")
        revoked = set() if not revocation else load_revocation(revocation, ca)
        now = time.time() if now_s is None else now_s
        files: dict[Path, tuple[Path, bool]] = {}  # each file once, however named; and
        for where in map(Path, certificates):       # whether a folder held it
            if where.is_dir():
                for p in sorted(where.glob("*.pem")):
                    if p.name not in (AUTHORITY_FILE, REVOCATION_FILE):
                        files.setdefault(p.resolve(), (p, True))
            else:
                files[where.resolve()] = (where, False)
        members: dict[int, list[Member]] = {}
        skipped: list[str] = []
        from cryptography.hazmat.primitives.serialization import Encoding

        not_believed: dict[tuple[int, bytes], str] = {}
        for path, in_folder in files.values():
            cert = load_certificate(path)
            if in_folder and not _is_vehicles(cert):
                skipped.append(f"{path}: not a vehicle's (a node's TLS certificate)")
                continue
            cert_platoon, vehicle_id = _check_issued(cert, ca, path)
            if cert_platoon != platoon:
                raise PkiError(f"certificate {path}: platoon {cert_platoon}'s, the authority "
                               f"is platoon {platoon}'s")
            member = Member(vehicle_id, cert.public_key(),
                            hashed_id8(cert.public_bytes(Encoding.DER)),
                            cert.not_valid_before_utc.timestamp(),
                            cert.not_valid_after_utc.timestamp(), cert.serial_number,
                            str(path))
            why = ""
            if member.serial in revoked:
                why = "revoked"
            elif not member.not_before_s <= now <= member.not_after_s:
                why = (f"not valid now ({_iso(member.not_before_s)} to "
                       f"{_iso(member.not_after_s)})")
            if why:
                skipped.append(f"{path}: {why}")
                not_believed[(vehicle_id, member.hashed_id)] = why
            else:
                members.setdefault(vehicle_id, []).append(member)
        return cls(ca, platoon, members, revoked, skipped, not_believed)

    def member(self, vehicle_id: int, hashed_id: bytes) -> Member | None:
        return self._by_id.get((vehicle_id, hashed_id))

    def verify(self, vehicle_id: int, hashed_id: bytes, data: bytes, signature: bytes,
               at_s: float) -> str | None:
        """None when ``signature`` (r || s, 64 bytes) is ``vehicle_id``'s over ``data``
        under the certificate ``hashed_id`` names, valid at ``at_s``; else why not."""
        member = self._by_id.get((vehicle_id, hashed_id))
        if member is None:
            why = self._not_believed.get((vehicle_id, hashed_id))
            if why is not None:
                return f"vehicle {vehicle_id}'s certificate {hashed_id.hex()} is {why}"
            if any(m.hashed_id == hashed_id for ms in self.members.values() for m in ms):
                return f"signed with another vehicle's certificate, claiming {vehicle_id}"
            return f"no certificate of vehicle {vehicle_id} with id {hashed_id.hex()}"
        if not member.not_before_s <= at_s <= member.not_after_s:
            return f"vehicle {vehicle_id}'s certificate is not valid at {_iso(at_s)}"
        if not _verify(member.public_key, data, signature):
            return f"the signature of vehicle {vehicle_id} does not verify"
        return None


def _iso(t_s: float) -> str:
    try:
        return datetime.datetime.fromtimestamp(t_s, datetime.UTC).isoformat(timespec="seconds")
    except (OverflowError, OSError, ValueError):
        return f"{t_s:g} s"


_ECDSA: Any = None


def _ecdsa() -> Any:
    global _ECDSA
    if _ECDSA is None:
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        _ECDSA = ec.ECDSA(hashes.SHA256())
    return _ECDSA


def _verify(public_key: Any, data: bytes, signature: bytes) -> bool:
    if len(signature) != SIGNATURE_BYTES:
        return False
    r, s = int.from_bytes(signature[:32], "big"), int.from_bytes(signature[32:], "big")
    if not (r and s):
        return False
    try:
        public_key.verify(encode_dss_signature(r, s), data, _ecdsa())
    except InvalidSignature:
        return False
    return True


class Signer:
    """A vehicle's own key and certificate: what it signs its beacons, claims and reports
    with."""

    def __init__(self, private_key: Any, vehicle_id: int, platoon_id: int, hashed_id: bytes
                 ) -> None:
        self._key = private_key
        self.vehicle_id = vehicle_id
        self.platoon_id = platoon_id
        self.hashed_id = hashed_id

    @classmethod
    def load(cls, private_key: Path | str, certificate: Path | str, authority: Path | str
             ) -> Signer:
        """The key (0600) must be the certificate's, the certificate the authority's and
        valid now."""
        import time

        from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

        key = load_private_key(private_key)
        cert = load_certificate(certificate)
        ca = load_certificate(authority)
        platoon, vehicle = _check_issued(cert, ca, Path(certificate))
        raw = PublicFormat.SubjectPublicKeyInfo
        if (key.public_key().public_bytes(Encoding.DER, raw)
                != cert.public_key().public_bytes(Encoding.DER, raw)):
            raise PkiError(f"private key {private_key} is not the key of certificate "
                           f"{certificate}")
        now = time.time()
        if not cert.not_valid_before_utc.timestamp() <= now <= cert.not_valid_after_utc.timestamp():
            raise PkiError(f"certificate {certificate} is not valid now (until "
                           f"{cert.not_valid_after_utc.isoformat(timespec='seconds')})")
        return cls(key, vehicle, platoon, hashed_id8(cert.public_bytes(Encoding.DER)))

    def sign(self, data: bytes) -> bytes:
        """ECDSA P-256 over SHA-256, as r || s (32 bytes each, big endian: 1609.2's)."""
        r, s = decode_dss_signature(self._key.sign(data, _ecdsa()))
        return r.to_bytes(32, "big") + s.to_bytes(32, "big")


def describe(path: Path | str, revocation: Path | str | None = None) -> list[str]:
    """What ``onboard keys show`` prints of a certificate, key, revocation list or folder."""
    from cryptography.hazmat.primitives.serialization import Encoding

    path = Path(path)
    if path.is_dir():
        lines: list[str] = []
        crl = path / REVOCATION_FILE
        for item in sorted(path.iterdir()):
            if item.suffix in (".pem", ".key") and not item.name.startswith("."):
                lines.extend(describe(item, crl if crl.exists() else None))
        return lines
    data = _read(path, "file")
    if b"PRIVATE KEY" in data:
        load_private_key(path)
        return [f"{path}: ECDSA P-256 private key, owner-only"]
    if b"X509 CRL" in data:
        x509 = _x509()
        crl = x509.load_pem_x509_crl(data)
        serials = ", ".join(f"{r.serial_number:x}" for r in crl) or "none"
        return [f"{path}: revocation list of {crl.issuer.rfc4514_string()}, "
                f"updated {crl.last_update_utc.isoformat(timespec='seconds')}, "
                f"revoked: {serials}"]
    cert = load_certificate(path)
    vehicle: int | None = None
    try:
        platoon, vehicle = _identity(cert)
        who = (f"platoon {platoon} authority" if vehicle is None
               else f"vehicle {vehicle} of platoon {platoon}")
    except ValueError:
        who = "a node's TLS certificate (no vehicle: it signs no beacon)"
    status = ""
    if revocation is not None and vehicle is not None:
        try:
            ca = load_certificate(Path(revocation).with_name(AUTHORITY_FILE))
            if cert.serial_number in load_revocation(revocation, ca):
                status = ", REVOKED"
        except PkiError:
            pass
    since = cert.not_valid_before_utc.isoformat(timespec="seconds")
    until = cert.not_valid_after_utc.isoformat(timespec="seconds")
    return [f"{path}: {who}, subject {cert.subject.rfc4514_string()}, serial "
            f"{cert.serial_number:x}, valid {since} to {until}, id "
            f"{hashed_id8(cert.public_bytes(Encoding.DER)).hex()}{status}"]
