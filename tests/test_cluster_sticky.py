"""Sticky sessions across servers: a client over a list of targets keeps each session id on
one server (gRPC ``ring_hash`` keyed by the ``session-id`` header), and spreads ids over them."""

from __future__ import annotations

from contextlib import ExitStack

import pytest
from helpcue.server.config import ServerConfig
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.targets import channel_target, parse_targets
from server_testing import RunningServer, estimates_of


def ended_sessions(server: RunningServer) -> float:
    assert server.server is not None
    value = server.server.metrics.registry.get_sample_value("helpcue_sessions_total", {"outcome": "client_end"})
    return value or 0.0


def test_targets_become_an_address_list_with_the_ring_hash_config() -> None:
    assert parse_targets(" 127.0.0.1:1, localhost:2 ,") == ["127.0.0.1:1", "localhost:2"]
    target, options = channel_target(["127.0.0.1:1", "localhost:2"])
    assert target == "ipv4:127.0.0.1:1,127.0.0.1:2"
    assert options == [("grpc.service_config",
                        '{"loadBalancingConfig": [{"ring_hash_experimental": {"requestHashHeader": "session-id"}}]}')]
    assert channel_target(["127.0.0.1:1"]) == ("127.0.0.1:1", [])
    with pytest.raises(ValueError, match="HOST:PORT"):
        channel_target(["127.0.0.1:1", "nope"])


def test_one_session_id_goes_to_the_same_server_of_three() -> None:
    inputs = [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(45)]
    with ExitStack() as stack:
        servers = [stack.enter_context(RunningServer(ServerConfig(port=0, metrics_port=None,
                                                                  warm_up_perception=False)))
                   for _ in range(3)]
        homes: dict[str, set[int]] = {}
        with Client(",".join(s.target for s in servers)) as client:
            for n in range(12):
                sid = f"robot-{n}"
                for _ in range(3):
                    before = [ended_sessions(s) for s in servers]
                    out = list(client.session(m.session_config(session_id=sid, lateness_budget_s=0), inputs))
                    assert out[0].started.session_id == sid and len(estimates_of(out)) == 2  # at 0 and 1 s
                    after = [ended_sessions(s) for s in servers]
                    served = [k for k in range(3) if after[k] > before[k]]
                    assert len(served) == 1
                    homes.setdefault(sid, set()).add(served[0])
            # a config without an id gets one before the call (the hash key), kept by the server
            out = list(client.session(m.session_config(lateness_budget_s=0), inputs))
            assert len(out[0].started.session_id) == 16
    assert all(len(h) == 1 for h in homes.values()), homes  # each id on one server, every time
    assert len(set().union(*homes.values())) >= 2  # and the ids spread (12 ids on one of 3: p = 3 ** -11)
