"""Many runs and what they are checked against: the process pool, the attack x defender
matrix, VeReMi datasets, the cross-check against SUMO's CC model."""
