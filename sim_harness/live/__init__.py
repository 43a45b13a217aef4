"""Live runs: the platoon world in real time around real daemon processes."""
