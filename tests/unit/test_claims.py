"""The daemon's network claim, as a token names it: parsed strictly, ordered by start time as
a number (then host and pid), signed under the vehicle's key."""

from __future__ import annotations

import pytest

from onboard.runtime.exclusive import Claim, ClaimError, claim_name, claim_tag, parse_claim


def test_a_claim_round_trips_signed_or_not() -> None:
    claim = Claim(1766200000123456789, "rig-host.local", 4242)
    assert parse_claim(claim_name(claim)) == claim
    signed = claim._replace(tag=claim_tag(b"k" * 16, 1, 3, claim))
    assert len(signed.tag) == 32 and parse_claim(claim_name(signed)) == signed
    # the tag binds platoon, vehicle and every field
    for other in (claim_tag(b"k" * 16, 2, 3, claim), claim_tag(b"k" * 16, 1, 4, claim),
                  claim_tag(b"k" * 16, 1, 3, claim._replace(pid=4243)),
                  claim_tag(b"j" * 16, 1, 3, claim)):
        assert other != signed.tag


def test_start_times_order_as_numbers() -> None:
    """As strings "10..." sorts before "9...": a daemon started at 9 s would have stopped for
    one started at 10 s."""
    nine, ten = parse_claim("9000000000-a-1"), parse_claim("10000000000-a-1")
    assert nine.order < ten.order
    assert "9000000000-a-1" > "10000000000-a-1"  # what the string compare said


@pytest.mark.parametrize("name", ["", "0", "0-x", "x-host-1", "1-host-x", "1--1",
                                  "1-host-1-" + "g" * 32, "1-ho st-1", "1-" + "h" * 254 + "-1",
                                  "1" * 21 + "-h-1", "1-h-" + "1" * 11, "-h-1"])
def test_what_is_not_a_claim_is_refused_by_name(name: str) -> None:
    with pytest.raises(ClaimError, match=r"is not|out of range"):
        parse_claim(name)
