"""Daemon configs for tests and rigs, written through the schema (never from templates)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from onboard.core.schema import to_toml
from onboard.runtime.daemon_config import AuthConfig, AuthScheme, DaemonConfig

# what a test's daemon authenticates with unless it says otherwise: nothing, said (the
# tests of signatures make a throwaway platoon: onboard.runtime.pki.make_platoon)
UNSIGNED = AuthConfig(scheme=AuthScheme.NONE)


def config_with(base: DaemonConfig | None = None, **sections: Any) -> DaemonConfig:
    """A daemon config from its defaults (beacons unauthenticated, said) with fields
    replaced; a section takes a dict, e.g. ``config_with(can={"interface": "virtual"},
    cycle={"vehicle_id": 4})``."""
    cfg = base or DaemonConfig(auth=UNSIGNED)
    for name, value in sections.items():
        if isinstance(value, dict):
            value = replace(getattr(cfg, name), **value)
        cfg = replace(cfg, **{name: value})
    return cfg


def write_config(path: Path, cfg: DaemonConfig) -> Path:
    path.write_text(to_toml(cfg))
    return path
