"""matplotlib for the daemon's own figures (``onboard profile --plot``): the ``plot`` extra,
imported only when a figure is asked for, never by the loop."""

from __future__ import annotations

from typing import Any


class PlotUnavailable(RuntimeError):
    pass


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise PlotUnavailable("plots need matplotlib: pip install 'platoon-guard[plot]'"
                              ) from err
    return plt
