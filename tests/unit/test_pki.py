"""Per-sender signatures with certificates: the authority, issue and revoke, the signed
beacon (version 3), what a receiver believes, the daemon's credentials and its claim."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from onboard.core.messages import Beacon, Mode
from onboard.runtime import pki
from onboard.runtime.beacon_wire import (
    BEACON_SIZE,
    SIGNED_SIZE,
    BeaconAuthError,
    BeaconFormatError,
    decode_beacon,
    encode_beacon,
)


@pytest.fixture(scope="module")
def platoon(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("pki")
    pki.make_platoon(folder, (1, 2, 3))
    return folder


def _trust(folder: Path, **kw: object) -> pki.TrustStore:
    return pki.TrustStore.load(folder / pki.AUTHORITY_FILE, [folder],
                               folder / pki.REVOCATION_FILE, **kw)  # type: ignore[arg-type]


def _beacon(sender: int = 2, seq: int = 7) -> Beacon:
    return Beacon(sender, seq, time.time(), 1234.5, 24.9, -0.3, 1.25, 0.125, 0.25, 3.0,
                  Mode.ACC, True)  # confidences f32-exact


def test_a_signed_beacon_round_trips_and_verifies(platoon: Path) -> None:
    signer = pki.load_signers(platoon, (2,))[2]
    wire = encode_beacon(_beacon(), signer)
    assert len(wire) == SIGNED_SIZE == 128 and wire[0] == 3
    sent = _beacon()
    assert decode_beacon(encode_beacon(sent, signer), _trust(platoon)) == sent
    assert decode_beacon(wire) is not None  # without a verifier it is read, not judged


def test_every_byte_is_covered(platoon: Path) -> None:
    """Flip any bit of the 128 bytes and the beacon is refused (format or signature)."""
    signer = pki.load_signers(platoon, (2,))[2]
    trust = _trust(platoon)
    wire = encode_beacon(_beacon(), signer)
    for i in range(len(wire)):
        bad = bytearray(wire)
        bad[i] ^= 0x10
        with pytest.raises(BeaconFormatError):
            decode_beacon(bytes(bad), trust)


def test_a_member_cannot_sign_as_another(platoon: Path) -> None:
    """Vehicle 2 holds only its own key: a beacon claiming the leader under its
    certificate is refused, and receivers hold no key that could sign."""
    signer = pki.load_signers(platoon, (2,))[2]
    with pytest.raises(BeaconAuthError, match="another vehicle's certificate"):
        decode_beacon(encode_beacon(_beacon(sender=1), signer), _trust(platoon))
    trust = _trust(platoon)
    assert all(not hasattr(m, "private_key") for ms in trust.members.values() for m in ms)


def test_another_authority_is_not_believed(platoon: Path, tmp_path: Path) -> None:
    pki.make_platoon(tmp_path, (2,))
    rogue = pki.load_signers(tmp_path, (2,))[2]
    with pytest.raises(BeaconAuthError, match="no certificate of vehicle 2"):
        decode_beacon(encode_beacon(_beacon(), rogue), _trust(platoon))
    # and its certificates are refused outright when put among the members'
    with pytest.raises(pki.PkiError, match="not issued by the authority"):
        pki.TrustStore.load(platoon / pki.AUTHORITY_FILE, [tmp_path / "vehicle-2.pem"])


def test_the_signature_covers_the_platoon(platoon: Path) -> None:
    """Domain separation: the same bytes, judged as platoon 2's, do not verify."""
    signer = pki.load_signers(platoon, (2,))[2]
    wire = encode_beacon(_beacon(), signer)
    trust = _trust(platoon)
    assert decode_beacon(wire, trust)
    trust.platoon_id = 2
    with pytest.raises(BeaconAuthError, match="does not verify"):
        decode_beacon(wire, trust)


def test_schemes_do_not_mix(platoon: Path) -> None:
    signer = pki.load_signers(platoon, (2,))[2]
    hmac_keys = {2: bytes(16)}
    with pytest.raises(BeaconAuthError, match="uses HMAC keys"):
        decode_beacon(encode_beacon(_beacon(), signer), hmac_keys)
    for unsigned in (encode_beacon(_beacon()), encode_beacon(_beacon(), bytes(16))):
        assert len(unsigned) == BEACON_SIZE
        with pytest.raises(BeaconAuthError, match="not signed"):
            decode_beacon(unsigned, _trust(platoon))


def test_a_revoked_certificate_is_not_believed(tmp_path: Path) -> None:
    pki.make_platoon(tmp_path, (1, 2))
    signer = pki.load_signers(tmp_path, (2,))[2]
    wire = encode_beacon(_beacon(), signer)
    assert decode_beacon(wire, _trust(tmp_path))
    assert pki.revoke(tmp_path, 2)
    trust = _trust(tmp_path)
    assert 2 not in trust.members and "revoked" in trust.skipped[0]
    with pytest.raises(BeaconAuthError, match="revoked"):
        decode_beacon(wire, trust)
    assert any("REVOKED" in line for line in pki.describe(tmp_path))


def test_a_revocation_list_must_be_the_authoritys(tmp_path: Path) -> None:
    pki.make_platoon(tmp_path / "a", (2,))
    pki.make_platoon(tmp_path / "b", (2,))
    with pytest.raises(pki.PkiError, match="not signed by the authority"):
        pki.TrustStore.load(tmp_path / "a" / pki.AUTHORITY_FILE, [tmp_path / "a"],
                            tmp_path / "b" / pki.REVOCATION_FILE)


def test_a_beacon_outside_its_certificates_validity_is_refused(platoon: Path) -> None:
    signer = pki.load_signers(platoon, (2,))[2]
    old = _beacon()._replace(sent_s=time.time() - 86400 * 2)  # before it was issued
    with pytest.raises(BeaconAuthError, match="not valid at"):
        decode_beacon(encode_beacon(old, signer), _trust(platoon))


def test_private_keys_are_owner_only_and_must_match(platoon: Path, tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    key.write_bytes((platoon / "vehicle-2.key").read_bytes())
    key.chmod(0o640)
    with pytest.raises(pki.PkiError, match="permissions 0640"):
        pki.load_private_key(key)
    with pytest.raises(pki.PkiError, match="is not the key of certificate"):
        pki.Signer.load(platoon / "vehicle-2.key", platoon / "vehicle-3.pem",
                        platoon / pki.AUTHORITY_FILE)
    junk = tmp_path / "junk.key"
    fd = os.open(junk, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"\xff\xfe not a key")
    os.close(fd)
    with pytest.raises(pki.PkiError, match="not an unencrypted PEM private key"):
        pki.load_private_key(junk)
    assert (platoon / "vehicle-2.key").stat().st_mode & 0o777 == 0o600
    assert (platoon / pki.AUTHORITY_KEY_FILE).stat().st_mode & 0o777 == 0o600


def test_an_authority_is_not_replaced_by_accident(platoon: Path) -> None:
    with pytest.raises(pki.PkiError, match="--force"):
        pki.init_authority(platoon, 1)


def test_a_certificate_names_its_vehicle_for_acls_and_tls(platoon: Path) -> None:
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    cert = pki.load_certificate(platoon / "vehicle-3.pem")
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    assert cn == "vehicle-3"  # what a zenoh router's cert_common_names matches
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert pki.vehicle_urn(1, 3) in san.get_values_for_type(x509.UniformResourceIdentifier)
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
    assert x509.ObjectIdentifier(pki.BEACON_SIGNING_OID) in eku


def test_onboard_keys_makes_and_shows_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    from onboard.runtime.cli import main

    folder = tmp_path / "pki"
    assert main(["keys", "init", str(folder), "--platoon", "7"]) == 0
    assert main(["keys", "issue", str(folder), "--vehicle", "1", "2"]) == 0
    assert main(["keys", "revoke", str(folder), "--vehicle", "2"]) == 0
    capsys.readouterr()
    assert main(["keys", "show", str(folder)]) == 0
    shown = capsys.readouterr().out
    assert "vehicle 1 of platoon 7" in shown and "REVOKED" in shown
    assert main(["keys", "revoke", str(folder), "--vehicle", "5"]) == 2
    assert "no certificate of vehicle 5" in capsys.readouterr().err
    (folder / "vehicle-1.key").chmod(0o644)
    assert main(["keys", "show", str(folder / "vehicle-1.key")]) == 2
    assert "chmod 600" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the daemon's


def test_the_daemons_credentials(platoon: Path) -> None:
    from onboard.runtime.credentials import load_credentials
    from onboard.runtime.daemon_config import AuthConfig, AuthScheme

    auth = AuthConfig(scheme=AuthScheme.ECDSA, **pki.auth_files(platoon, 3))
    creds = load_credentials(auth, 1, 3, (1, 2))
    assert creds.status_value == 2 and creds.signer is not None
    assert isinstance(creds.verifier, pki.TrustStore)
    with pytest.raises(pki.PkiError, match="vehicle 3 of platoon 1's; this daemon is "
                       "vehicle 4"):
        load_credentials(auth, 1, 4, (1, 3))
    with pytest.raises(pki.PkiError, match=r"no certificate believed for senders \[9\]"):
        load_credentials(auth, 1, 3, (1, 9))
    none = load_credentials(AuthConfig(scheme=AuthScheme.NONE), 1, 3, (1, 2))
    assert none.status_value == 0 and none.verifier is None and "NOT" in none.summary


def test_a_config_file_must_say_its_scheme(tmp_path: Path) -> None:
    from onboard.core.schema import ConfigError
    from onboard.runtime.daemon_config import load, parse

    path = tmp_path / "d.toml"
    path.write_text("vehicle_id = 3\n")
    with pytest.raises(ConfigError, match='scheme = "none"'):
        load(path)
    with pytest.raises(ConfigError, match="hmac scheme's"):
        parse('[auth]\nbeacon_keys = "k.toml"\n')
    path.write_text('[auth]\nscheme = "none"\n')
    assert load(path).auth.scheme == "none"


def test_claims_are_signed_and_believed_as_the_vehicles_only(platoon: Path) -> None:
    from onboard.runtime.exclusive import Claim, SignedClaims, claim_body, parse_claim

    trust = _trust(platoon)
    signers = pki.load_signers(platoon, (2, 3))
    mine = SignedClaims(signers[3], trust)
    claim = Claim(1_700_000_000_000_000_000, "host", 42)
    body = claim_body(1, 3, claim)
    tag = mine.tag(body)
    assert parse_claim(f"{claim.start_ns}-host-42-{tag}").tag == tag
    assert mine.verify(body, tag)
    assert not mine.verify(claim_body(1, 3, claim._replace(pid=43)), tag)
    other = SignedClaims(signers[2], trust).tag(body)  # vehicle 2 speaking for 3
    assert not mine.verify(body, other)
    assert not mine.verify(body, "ab" * 72)


# ----------------------------------------------------------------------------- reports


def _detection() -> tuple:
    """A cycle state and output as the core leaves them when the guard falls back for a
    detection (the cycle core on hand-built inputs, a scorer that always reports)."""
    from onboard.core.config import CycleConfig
    from onboard.core.cycle import initial_state, step
    from onboard.core.detector import DetectorOutput
    from onboard.core.messages import CycleInputs, EgoSample, RadarSample

    class Always:
        def score(self, features: object, cycle: int) -> DetectorOutput:
            return DetectorOutput(1.0, True)

    cfg = CycleConfig()
    state = initial_state(0.0)
    out = None
    for k in range(60):
        t = k * 0.01
        beacons = (Beacon(2, k + 1, t, 1000.0 + 25.0 * t, 25.0, 0.0),
                   Beacon(1, k + 1, t, 1100.0 + 25.0 * t, 25.0, 0.0))
        state, out = step(state, CycleInputs(t, beacons, RadarSample(2.0, 0.0, True, t),
                                             EgoSample(25.0, 0.0, t)), cfg, Always())
    return state, out


def test_a_misbehaviour_report_is_signed_evidence(platoon: Path) -> None:
    import json

    from onboard.runtime.misbehaviour import (
        Reporter,
        ReportError,
        is_detection,
        sign_report,
        verify_report,
    )

    signers = pki.load_signers(platoon, (2, 3))
    evidence = [encode_beacon(_beacon(seq=s), signers[2]) for s in range(1, 9)]
    sent: list[bytes] = []

    class Publisher:
        def put(self, payload: bytes) -> None:
            sent.append(payload)

    state, out = _detection()
    assert is_detection(out)
    reporter = Reporter(Publisher(), 1, 3, 2, "residual_cusum", lambda: evidence, signers[3])
    assert reporter.observe(state, out, 100.0) is not None
    assert reporter.observe(state, out, 100.5) is None  # one a second at most
    assert reporter.observe(state, out, 101.0) is not None and reporter.sent == 2
    trust = _trust(platoon)
    body = verify_report(sent[0], trust)
    assert body["reporter"] == 3 and body["suspect"] == 2 and body["platoon"] == 1
    assert body["observation"]["detector"]["report"] is True
    assert body["observation"]["mode"] != "CACC" and "POLICY" in body["observation"]["reasons"]
    # the evidence: the suspect's last five beacons, still verifiable as vehicle 2's
    assert len(body["evidence"]["beacons"]) == 5
    for wire in body["evidence"]["beacons"]:
        assert decode_beacon(bytes.fromhex(wire), trust).sender_id == 2
    # any change to the body, or a signer that is not the reporter, is refused
    envelope = json.loads(sent[0])
    envelope["report"]["suspect"] = 1
    with pytest.raises(ReportError, match="does not verify"):
        verify_report(json.dumps(envelope).encode(), trust)
    forged = json.loads(sign_report(body, signers[2]))  # vehicle 2 speaking as 3
    with pytest.raises(ReportError, match="another vehicle's certificate"):
        verify_report(json.dumps(forged).encode(), trust)
    with pytest.raises(ReportError, match="not signed"):
        verify_report(sign_report(body), trust)
    for junk in (b"", b"{}", b"\xff" * 10, json.dumps({"report": 1}).encode()):
        with pytest.raises(ReportError):
            verify_report(junk, trust)


def test_no_report_without_a_detection() -> None:
    from onboard.runtime.misbehaviour import is_detection

    _, out = _detection()
    assert not is_detection(out._replace(mode=Mode.CACC))
    calm = out._replace(detection=out.detection._replace(report=False),
                        command=out.command._replace(checks=0))
    assert not is_detection(calm)  # out of CACC with nothing to show: no one's fault


def test_a_revocation_while_running_is_honoured(tmp_path: Path) -> None:
    """The daemon's watch reads the revocation list again when it changes and hands the
    rebuilt store over whole: vehicle 2, revoked while it runs, is refused from then on."""
    from onboard.runtime.credentials import RevocationWatch, load_credentials
    from onboard.runtime.daemon_config import AuthConfig, AuthScheme

    pki.make_platoon(tmp_path, (1, 2, 3))
    creds = load_credentials(AuthConfig(scheme=AuthScheme.ECDSA, **pki.auth_files(tmp_path, 3)),
                             1, 3, (1, 2))
    assert creds.reload is not None and creds.revocation.endswith(pki.REVOCATION_FILE)
    wire = encode_beacon(_beacon(), pki.load_signers(tmp_path, (2,))[2])
    assert decode_beacon(wire, creds.verifier)
    stores: list[pki.TrustStore] = []
    watch = RevocationWatch(creds.revocation, creds.reload, stores.append, interval_s=0.05)
    try:
        time.sleep(0.2)
        assert stores == []  # nothing changed, nothing read again
        pki.revoke(tmp_path, 2)
        deadline = time.monotonic() + 5.0
        while not stores and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        watch.close()
    assert stores and 2 not in stores[-1].members and 1 in stores[-1].members
    with pytest.raises(BeaconAuthError, match="revoked"):
        decode_beacon(wire, stores[-1])
