"""The vehicle-side CAN database, shipped as the package data ``onboard.dbc``."""
