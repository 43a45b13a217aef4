"""Example daemon configurations, shipped as the package data ``onboard.configs``."""
