"""The gRPC server: ``helpcue serve``. Packages by role, each importing only those below it
(``[tool.importlinter]``'s "server packages" contract):

- top: :mod:`~helpcue.server.app` (:func:`~helpcue.server.app.create_server`,
  :func:`~helpcue.server.app.serve`, drain: the composition root) and
  :mod:`~helpcue.server.workers` (``--workers N``: N processes behind one port, one
  metrics endpoint);
- :mod:`helpcue.server.transport`: the gRPC surface. ``wire`` (a client message decoded
  once into an op, events encoded), ``servicer`` (``helpcue.v1.NeedService``), ``admin``
  (``helpcue.v1.ModelAdmin``), ``admission`` (room for a call), ``connections`` (the
  connection guard), ``security`` (TLS, bearer tokens, bind rules), ``reflection``,
  ``record`` (a session recorded to MCAP), ``worker_peers`` (the admin on every worker,
  health over all, hand-overs);
- :mod:`helpcue.server.sessions`: live sessions. ``live`` (:class:`LiveSession`, the one
  object holding an attached session's state in the server), ``registry`` (the open
  sessions, idle timeout, resume, drain), ``session_core`` (the op-stream driver with the
  server's view of its outputs), ``processor`` (inputs through perception to ops),
  ``queues``, ``fair_pool``, ``batcher`` (ops applied and fused in batches on the engine
  thread), ``events`` (what a session produces before it becomes proto), ``checkpoints``
  (a session's checkpoints in the store, resumes from them);
- :mod:`helpcue.server.models`: model versions. ``registry`` (loaded versions, defaults,
  canaries), ``server_default`` (the server's default bundle and its canary, a collaborator
  of the registry), ``serving_state`` (the registry's state across restarts and workers),
  ``validation`` (load, check and warm up one version);
- :mod:`helpcue.server.state`: state outside a process. ``state_store`` (Redis: sealed
  records, claims, the shared ledger), ``snapshot_ledger`` (a snapshot's single use),
  ``resumable`` (the detached sessions kept for a resume, a quota per principal);
- :mod:`helpcue.server.observability`: ``metrics`` (Prometheus), ``logs``;
- beside them, used by all: :mod:`~helpcue.server.config` (the frozen
  :class:`ServerConfig` tree) with :mod:`~helpcue.server.config_sources` (file,
  environment, flags), :mod:`~helpcue.server.status` (the one error → gRPC status
  mapping) and :mod:`~helpcue.server.tasks` (stopping a background task).

The perception stages a session runs live in :mod:`helpcue.perception`, shared with
``helpcue score``.
"""

from __future__ import annotations

from helpcue.server.config import ServerConfig

__all__ = ["ServerConfig"]
