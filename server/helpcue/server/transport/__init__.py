"""The gRPC surface: the wire format (decode a client message once into an op, encode events),
the NeedService and ModelAdmin servicers, admission, connections, security (principals and
tokens), reflection, the recorder of sessions, and the admin calls across workers. Imports
sessions, models, state, observability and the config."""
