"""The gRPC server: ``helpcue serve``.

One concept per module:

- :mod:`~helpcue.server.config`: the frozen :class:`ServerConfig` tree (file, environment,
  flags), and :mod:`~helpcue.server.config_sources` reading its sources' values;
- :mod:`~helpcue.server.app`: :func:`~helpcue.server.app.create_server`, :func:`~helpcue.server.app.serve`, drain;
- :mod:`~helpcue.server.workers`: ``--workers N``: N server processes behind one port, one metrics endpoint;
- :mod:`~helpcue.server.worker_peers`: inside a worker: the admin on every worker, health over all, hand-overs;
- :mod:`~helpcue.server.servicer`: ``helpcue.v1.NeedService``, proto ↔ engine translation only;
- :mod:`~helpcue.server.wire`: proto messages → engine inputs and session options, events → proto;
- :mod:`~helpcue.server.admission`: room for a call (unconfigured streams, unary calls);
- :mod:`~helpcue.server.connections`: the connection guard (first-call deadline, per-peer limit);
- :mod:`~helpcue.server.sessions`: the live sessions' registry, idle timeout, resume, drain;
- :mod:`~helpcue.server.resumable`: the detached sessions kept for a resume, a quota per principal;
- :mod:`~helpcue.server.snapshot_ledger`: the snapshots' single use, and sessions ended after one was taken;
- :mod:`~helpcue.server.state_store`: the session state store (Redis): sealed records, claims, the shared ledger;
- :mod:`~helpcue.server.checkpoints`: each session's checkpoints in the store, and resumes from them;
- :mod:`~helpcue.server.processor`: each session's inputs through perception to engine ops;
- :mod:`~helpcue.server.live`: one attached session: options, pending ops, outputs;
- :mod:`~helpcue.server.record`: recording a session to MCAP (``SessionConfig.record``);
- :mod:`~helpcue.server.queues`: per-session input queues and their policies;
- :mod:`~helpcue.server.fair_pool`: blocking jobs of many sessions shared by used time;
- :mod:`~helpcue.server.session_core`: a session's engine side, the op-stream driver
  (:mod:`helpcue.driver`) with the server's view of its outputs;
- :mod:`~helpcue.server.batcher`: the sessions' ops applied and fused in batches on the engine thread;
- :mod:`~helpcue.server.events`: what a session produces before it becomes proto;
- :mod:`~helpcue.server.status`: the one error → gRPC status mapping;
- :mod:`~helpcue.server.registry`: the model registry (loaded versions, defaults, canaries);
- :mod:`~helpcue.server.server_default`: the server's default bundle and its canary;
- :mod:`~helpcue.server.serving_state`: the registry's state file across restarts;
- :mod:`~helpcue.server.validation`: load, check and warm up one bundle version;
- :mod:`~helpcue.server.admin`: ``helpcue.v1.ModelAdmin``, the registry over gRPC;
- :mod:`~helpcue.server.security`: TLS, bearer tokens, bind rules;
- :mod:`~helpcue.server.reflection`: gRPC server reflection;
- :mod:`~helpcue.server.metrics`: Prometheus; :mod:`~helpcue.server.logs`: structured logs.

The perception stages a session runs live in :mod:`helpcue.perception`, shared with
``helpcue score``.
"""

from __future__ import annotations

from helpcue.server.config import ServerConfig

__all__ = ["ServerConfig"]
