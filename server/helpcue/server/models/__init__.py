"""Model versions in a serving process: the registry of loaded bundle versions (load, default,
canary, rollback), the server-default track it holds, the state workers share, and the
validation of a version before it serves. Imports the config and observability only."""
