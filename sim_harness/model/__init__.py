"""The platoon model, one for both worlds: vehicles and their dynamics, the controllers and
their spacing policies, the leader's manoeuvres, traffic, the V2V channel, the per-step
record of a run and its metrics (string stability among them). Imports nothing of the
worlds that drive it, nor of studies, experiments, reports or the CLI."""
