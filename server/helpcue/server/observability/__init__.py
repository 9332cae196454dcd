"""Metrics and logs of the server: the Prometheus series (one registry per process; the parent of
``--workers`` aggregates) and the log set-up. Imports nothing of the server."""
