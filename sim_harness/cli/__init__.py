"""The ``platoon-sim`` command line."""
