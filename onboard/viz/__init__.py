"""What a run did, as topics the field's viewers read (Foxglove, Lichtblick, PlotJuggler).

``schemas`` names every topic and its JSON schema; ``guard_topics`` turns a cycle's inputs
and outputs into the guard's messages (one builder for the daemon, replay and both
worlds); ``sink`` writes them to an MCAP file or serves them over Foxglove's WebSocket
protocol (the ``viz`` extra: foxglove-sdk); ``export`` turns a JSON-lines recording into
MCAP. Nothing here is imported by the cycle: a daemon without the extra runs as before.
"""
