"""The README's set-up commands and CI stay in step."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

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
    # and the soaks the default run leaves out, right after it
    assert ci[ci.index(_setup_commands()[1]) + 3] == "python3 -m pytest -q -m soak"


def test_the_readme_shows_the_way_in_and_links_the_rest() -> None:
    """Under 300 lines: the results, benchmarks and each command's detail live in docs/."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 300
    for page in ("docs/results.md", "docs/usage.md", "docs/perf/README.md",
                 "docs/architecture.md"):
        assert f"]({page})" in text, page
        assert (ROOT / page).exists(), page


def test_the_quick_run_leaves_out_every_live_test() -> None:
    """``-m "not live and not slow"`` (the README's quick run) selects nothing under
    tests/live/: the live marker is set by the folder, not by hand."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                           "-p", "no:cacheprovider", "-m", "not live and not slow",
                           str(ROOT / "tests" / "live")], capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 5, done.stdout[-2000:]  # pytest: no tests collected
    assert "deselected" in done.stdout


def _block_after(heading: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1]
    block = re.search(r"```(?:sh|bash|shell|console)?\n(.*?)```", section, re.S)
    assert block, f"README.md's {heading!r} has no shell block"
    return [line for line in block.group(1).splitlines() if line.strip()]


@pytest.mark.slow
def test_look_at_a_run_runs_as_written(tmp_path: Path) -> None:
    """The section's commands (but the install) make the file and the picture it shows."""
    pytest.importorskip("foxglove")
    pytest.importorskip("matplotlib")
    import subprocess

    commands = [c for c in _block_after("Look at a run") if "pip install" not in c]
    assert any("--mcap out/look/s1.mcap" in c for c in commands)
    for command in commands:
        done = subprocess.run(["bash", "-c", command], cwd=tmp_path, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0, (command, done.stderr[-2000:])
    assert "/vehicle/3/guard" in done.stdout
    assert (tmp_path / "out/look/s1.png").stat().st_size > 50_000
    text = (ROOT / "README.md").read_text()
    assert "](docs/img/look_s1.png)" in text and (ROOT / "docs/img/look_s1.png").exists()
