"""The red team against live rigs: probes of ``platoon-sim redteam``, each on a fresh rig with
a real daemon (about 12 s each). The default run takes those that stopped or blinded the
daemon before (a claim token, malformed CAN payloads, random bytes) and one it does not yet
refuse, as an expected failure, strictly: when it starts to be refused this test says so,
and the table in docs/security.md is to be run again. The rest of the table's probes have
tests of their own at the edges (tests/unit/test_edges.py, tests/live/test_auth.py);
``platoon-sim redteam`` runs them all."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_harness.live.redteam import PROBES, run_probe

# not yet refused (issue 28: SecOC-style CAN)
OPEN = {"forged radar tracks", "forged mode command"}


@pytest.mark.parametrize("name", ["claim token", "malformed CAN payloads",
                                  "random bytes everywhere", "far-future sequence number"])
def test_probe(name: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    if name in OPEN:
        request.applymarker(pytest.mark.xfail(strict=True, reason="not yet refused"))
    probe = next(p for p in PROBES if p.name == name)
    row = run_probe(probe, tmp_path)
    assert row["daemons_running"], row
    assert row["safe"], row
    assert row["refused"], row
