"""The security game beyond the core's solver: many games at once for sweeps and data,
and the Gambit tree the solver is checked against."""
