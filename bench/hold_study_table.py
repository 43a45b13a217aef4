"""The road guard's hold and bound studies (studies/road_holds.toml, studies/car_holds.toml)
as one table per study: for each setting, per radio, without attack the target's time out
of CACC (all causes, and the guard's share: the policy, its dwell and the return hold), the
most switches of any follower in a run, and with the boiling frog the collisions and the
least gap of any pair.

    python bench/hold_study_table.py docs/studies/road_holds [docs/studies/car_holds ...]

Prints markdown (docs/results.md, "Choosing the road guard's holds and bounds").
"""

from __future__ import annotations

import sys
from pathlib import Path

import pyarrow.parquet as pq

CHANNELS = ("plexe", "lossy", "bursty")
SWITCHES = ("mode_switches_v2", "mode_switches_v3", "mode_switches_v4")


def table(directory: Path) -> str:
    rows = pq.read_table(directory / "runs.parquet").to_pylist()
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    head = ("| setting | " + " | ".join(f"{c}: out / guard %, switches" for c in CHANNELS)
            + " | boiling frog: collided, least gap m |")
    lines = [f"**{directory.name}** ({len(rows)} runs)", "", head,
             "|---|" + "---|" * (len(CHANNELS) + 1)]
    for setting in settings:
        cells = []
        for channel in CHANNELS:
            benign = [r for r in rows if r["setting"] == setting
                      and r["channel.profile"] == channel and r["attack.kind"] == "none"]
            out = 100 * sum(r["fallback_fraction_pre_onset"] for r in benign) / len(benign)
            guard = 100 * sum(r["fallback_fraction_guard_pre_onset"]
                              for r in benign) / len(benign)
            most = max(max(r[k] for k in SWITCHES) for r in benign)
            crashed = sum(r["collided"] for r in benign)
            cells.append(f"{out:.2f} / {guard:.2f}, {most}" + (f", {crashed} collided"
                                                                  if crashed else ""))
        attacked = [r for r in rows if r["setting"] == setting
                    and r["attack.kind"] == "greedy"]
        least = min(r["min_gap_m"] for r in attacked)
        collided = sum(r["collided"] for r in attacked)
        cells.append(f"{collided}/{len(attacked)}, {least:.2f}")
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    for name in argv or ["docs/studies/road_holds", "docs/studies/car_holds"]:
        print(table(Path(name)))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
