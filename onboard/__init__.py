"""The onboard security runtime: the pure cycle core the daemon and the simulator share."""

__version__ = "0.1.0"
