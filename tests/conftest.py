"""Fixtures and helpers every layer of the suite shares: daemon configs written through the
schema (never from string templates), the shipped model, loopback endpoints."""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from onboard.runtime.zenoh_config import free_loopback_port
from tests.support.configs import config_with, write_config

# A suite started in the background of a shell (``nohup pytest &``, some CI runners) starts
# with SIGINT ignored, and an ignored signal stays ignored across exec: the tests that stop
# a command with Ctrl-C would find it deaf. Caught here, SIGINT is back to its default in
# every process the tests start.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


LIVE = Path(__file__).parent / "live"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test under tests/live/ is ``live`` (real processes, zenoh sessions, wall time):
    the quick run leaves them out with ``-m "not live and not slow"``."""
    for item in items:
        if LIVE in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.live)


@pytest.fixture
def daemon_toml(tmp_path: Path) -> Callable[..., Path]:
    """``daemon_toml(**sections)``: a config file in the test's folder (see config_with)."""
    count = iter(range(1000))

    def make(**sections: Any) -> Path:
        return write_config(tmp_path / f"daemon{next(count)}.toml", config_with(**sections))

    return make


@pytest.fixture
def loopback_endpoint() -> Callable[[], str]:
    return lambda: f"tcp/127.0.0.1:{free_loopback_port()}"
