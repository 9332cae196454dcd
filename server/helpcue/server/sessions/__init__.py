"""Live sessions: a session's queues, fair pools and batcher, its core (the engine's driver with
the server's view of outputs), perception processing, checkpoints, and the registry of open
sessions. ``live.LiveSession`` is the one object holding a session's state in the server.
Imports the config, state and observability packages and the engine's layers, never
models or transport."""
