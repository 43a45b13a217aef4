"""The red team against live rigs: probes of ``platoon-sim redteam``, each on a fresh rig with
a real daemon (about 12 s each): soaks, which CI runs after the default run (``python3 -m
pytest -q -m soak``). They take those that stopped, blinded or locked out the daemon before
(a claim token, a far-future sequence number; malformed payloads and random bytes are
tests/live/test_random_bytes.py's) and the forged mode command the vehicle obeyed before
SecOC; each must be refused with every daemon running.
The rest of the table's probes have tests of their own at the edges
(tests/unit/test_edges.py, tests/unit/test_secoc.py, tests/live/test_auth.py); ``platoon-
sim redteam`` runs them all."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_harness.live.redteam import PROBES, run_probe

pytestmark = pytest.mark.soak  # a fresh rig a probe: CI runs them with -m soak


# malformed CAN payloads and random bytes everywhere: tests/live/test_random_bytes.py puts
# both on a real daemon for 30 s
@pytest.mark.parametrize("name", ["claim token", "far-future sequence number",
                                  "forged mode command"])
def test_probe(name: str, tmp_path: Path) -> None:
    probe = next(p for p in PROBES if p.name == name)
    row = run_probe(probe, tmp_path)
    assert row["daemons_running"], row
    assert row["safe"], row
    assert row["refused"], row
