"""A session's resumable state outside its process: the Redis state store, the ledger of snapshots
already used, and the record of resumable sessions. Imports nothing of the server."""
