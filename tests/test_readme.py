"""The README's set-up commands and CI stay in step."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setup_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```(?:sh|bash|shell|console)?\n(.*?)```", text, re.S)
    assert block, "README.md must open with a fenced shell block"
    return [line for line in block.group(1).splitlines()
            if line.strip() and not line.strip().startswith("#")]


def test_readme_opens_with_the_two_setup_commands() -> None:
    commands = _setup_commands()
    assert len(commands) == 2
    assert "platoon-sim" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _setup_commands()[1] in ci
