"""A simulated run as the field's viewers read it: the world's topics (every vehicle's true
state, a 3D scene of the platoon, the channel's fate of every beacon, the attacker's
events) beside each guard's (:mod:`onboard.viz.guard_topics`), recorded to MCAP or served
live over Foxglove's WebSocket protocol (:mod:`onboard.viz.sink`)."""
