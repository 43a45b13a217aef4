"""Misbehaviour reports, in the spirit of ETSI TS 103 759: when the guard falls back for a
detection (its policy chose the fallback while the detector reported or a plausibility
check failed), the daemon publishes what it saw, signed, on a key expression of its own:

    platoon/<p>/misbehaviour/<reporter>

A report is JSON (TS 103 759's ASN.1 is not ours to ship), an envelope around its body:

    {"report": {...}, "scheme": "ecdsa", "signer": "<HashedId8 hex>", "signature": "<hex>"}

The body names the reporter, the platoon, when, the suspect (the predecessor: the detector
and the checks judge its beacons against the radar), the observation (the mode, the
reasons, P(acc) and P(a), the detector's model, score and report, the checks that failed,
the spacing error) and the evidence: the suspect's last beacons as they came on the wire,
still signed by their sender, so whoever receives the report can check them too, and the
radar and ego samples they were judged against. The signature is the reporter's, ECDSA
under its certificate (or its HMAC key, or none under ``[auth] scheme = "none"``), over the
body's canonical JSON behind a domain string. One report per suspect a second at most.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import time
from collections.abc import Mapping
from typing import Any

from onboard.core.checks import CHECK_NAMES
from onboard.core.cycle import CycleOutputs, CycleState
from onboard.core.messages import Mode, Reason
from onboard.runtime.ratelog import RateLimitedLog

REPORT_KEY = "platoon/{platoon}/misbehaviour/{reporter}"
REPORT_DOMAIN = b"platoon-guard misbehaviour report\0"
REPORT_VERSION = 1
EVIDENCE_BEACONS = 5  # the suspect's last beacons a report carries


class ReportError(ValueError):
    """A report that is not one, or whose signature does not verify."""


def report_key(platoon_id: int, reporter: int | str) -> str:
    return REPORT_KEY.format(platoon=platoon_id, reporter=reporter)


def canonical(body: Mapping[str, Any]) -> bytes:
    return REPORT_DOMAIN + json.dumps(body, sort_keys=True, separators=(",", ":"),
                                      allow_nan=False).encode()


def is_detection(out: CycleOutputs) -> bool:
    """The guard fell back by its policy while the evidence spoke: the detector reported
    or a check failed (a fallback for beacon loss or a sensor fault is no one's fault)."""
    return (out.mode is not Mode.CACC and bool(out.reason & Reason.POLICY)
            and (bool(out.detection.report) or bool(out.command.checks)))


def build_report(platoon_id: int, reporter: int, suspect: int, state: CycleState,
                 out: CycleOutputs, now_s: float, model: str,
                 beacons: list[bytes]) -> dict[str, Any]:
    checks = out.command.checks
    radar, ego = state.radar, state.ego

    def finite(x: float | None) -> float | None:
        return None if x is None or x != x or x in (float("inf"), float("-inf")) else x

    return {
        "type": "platoon-guard misbehaviour report", "version": REPORT_VERSION,
        "platoon": platoon_id, "reporter": reporter, "generated_s": now_s,
        "suspect": suspect,
        "observation": {
            "mode": out.mode.name,
            "reasons": [r.name for r in Reason if r and out.reason & r],
            "p_acc": finite(out.p_acc), "p_attack": finite(out.command.p_attack),
            "detector": {"model": model, "score": finite(out.detection.score),
                         "report": bool(out.detection.report)},
            "checks_failed": [name for i, name in enumerate(CHECK_NAMES) if checks >> i & 1],
            "spacing_error_m": finite(out.eps_filt_m)},
        "evidence": {
            "beacons": [b.hex() for b in beacons[-EVIDENCE_BEACONS:]],
            "radar": None if radar is None else {"gap_m": finite(radar.gap_m),
                                                 "rel_speed_mps": finite(radar.rel_speed_mps),
                                                 "t_s": radar.t_s},
            "ego": None if ego is None else {"speed_mps": finite(ego.speed_mps),
                                             "accel_mps2": finite(ego.accel_mps2),
                                             "t_s": ego.t_s}}}


def sign_report(body: dict[str, Any], signer: Any = None, hmac_key: bytes | None = None
                ) -> bytes:
    """The envelope, signed with ``signer`` (a pki.Signer), tagged with ``hmac_key``, or
    neither (``scheme`` none)."""
    data = canonical(body)
    if signer is not None:
        envelope = {"report": body, "scheme": "ecdsa", "signer": signer.hashed_id.hex(),
                    "signature": signer.sign(data).hex()}
    elif hmac_key is not None:
        envelope = {"report": body, "scheme": "hmac", "signer": "",
                    "signature": hmac.new(hmac_key, data, hashlib.sha256).hexdigest()}
    else:
        envelope = {"report": body, "scheme": "none", "signer": "", "signature": ""}
    return json.dumps(envelope, separators=(",", ":"), allow_nan=False).encode()


def verify_report(payload: bytes, verifier: Any = None, max_bytes: int = 65536
                  ) -> dict[str, Any]:
    """The body of a report whose signature verifies as its reporter's under ``verifier``
    (a pki.TrustStore, HMAC keys by vehicle, or None: read, not verified). ReportError,
    naming why, otherwise."""
    from onboard.runtime.pki import TrustStore

    if len(payload) > max_bytes:
        raise ReportError(f"report of {len(payload)} bytes, more than {max_bytes}")
    try:
        envelope = json.loads(payload)
        body, scheme = envelope["report"], envelope["scheme"]
        reporter = int(body["reporter"])
        signature = bytes.fromhex(envelope["signature"])
        signer = bytes.fromhex(envelope["signer"])
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as err:
        raise ReportError(f"not a misbehaviour report ({err})") from None
    if not isinstance(body, dict) or body.get("type") != "platoon-guard misbehaviour report":
        raise ReportError("not a misbehaviour report")
    if verifier is None:
        return body
    data = canonical(body)
    if isinstance(verifier, TrustStore):
        if scheme != "ecdsa":
            raise ReportError(f"report of vehicle {reporter} is not signed (scheme {scheme})")
        why = verifier.verify(reporter, signer, data, signature, time.time())
        if why is not None:
            raise ReportError(f"report claiming vehicle {reporter}: {why}")
        return body
    key = verifier.get(reporter)
    if scheme != "hmac" or key is None or not hmac.compare_digest(
            signature, hmac.new(key, data, hashlib.sha256).digest()):
        raise ReportError(f"report claiming vehicle {reporter}: the tag does not verify")
    return body


class Reporter:
    """Watches the cycle's outputs (from the loop, after each cycle) and publishes a
    report on each detection, one per suspect a second at most; ``sent`` counts them."""

    def __init__(self, publisher: Any, platoon_id: int, reporter: int, suspect: int,
                 model: str, evidence: Any, signer: Any = None,
                 hmac_key: bytes | None = None, min_interval_s: float = 1.0) -> None:
        """``evidence()``: the suspect's last beacons as they came (raw payloads)."""
        self._publisher = publisher
        self.platoon_id, self.reporter, self.suspect = platoon_id, reporter, suspect
        self.model = model
        self._evidence = evidence
        self._signer, self._hmac_key = signer, hmac_key
        self.min_interval_s = min_interval_s
        self._last_s = -float("inf")
        self.sent = 0
        self.failed = 0
        self._log = RateLimitedLog(logging.getLogger(__name__))

    def observe(self, state: CycleState, out: CycleOutputs, now_s: float) -> bytes | None:
        if not is_detection(out) or now_s - self._last_s < self.min_interval_s:
            return None
        self._last_s = now_s
        body = build_report(self.platoon_id, self.reporter, self.suspect, state, out, now_s,
                            self.model, list(self._evidence()))
        try:
            payload = sign_report(body, self._signer, self._hmac_key)
            self._publisher.put(payload)
        except Exception as err:  # a report lost is said, the loop goes on
            self._log.warning("report", "misbehaviour report not sent: %r", err)
            self.failed += 1
            return None
        self.sent += 1
        return payload
