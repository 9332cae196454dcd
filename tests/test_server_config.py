"""ServerConfig: defaults < TOML file < HELPCUE_* environment < flags; every bad value names its field."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpcue.cli import build_parser
from helpcue.errors import ParameterError
from helpcue.server.config import ServerConfig


def test_sources_and_precedence(tmp_path: Path) -> None:
    f = tmp_path / "server.toml"
    f.write_text('[server]\nport = 6000\nmax_sessions = 10\nbundles = ["default:1"]\nidle_timeout_s = 12.5\n')
    cfg = ServerConfig.from_sources(file=f)
    assert (cfg.port, cfg.max_sessions, cfg.bundles, cfg.idle_timeout_s) == (6000, 10, ("default:1",), 12.5)
    env = {"HELPCUE_MAX_SESSIONS": "20", "HELPCUE_METRICS_PORT": "off", "HELPCUE_INSECURE": "false", "OTHER": "x"}
    cfg = ServerConfig.from_sources(file=f, env=env)
    assert (cfg.port, cfg.max_sessions, cfg.metrics_port) == (6000, 20, None)
    cfg = ServerConfig.from_sources(file=f, env=env, overrides={"max_sessions": "30", "bundles": "a,b:2"})
    assert (cfg.max_sessions, cfg.bundles) == (30, ("a", "b:2"))
    assert ServerConfig.bundle_spec("b:2") == ("b", 2)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"port": "70000"}, "port"),
        ({"max_sessions": "0"}, "max_sessions"),
        ({"max_sessions": "many"}, "max_sessions"),
        ({"idle_timeout_s": "-1"}, "idle_timeout_s"),
        ({"lateness_budget_s": "20", "max_lateness_budget_s": "10"}, "lateness_budget_s"),
        ({"bundles": "bad name!"}, "bundles"),
        ({"bundles": "default:0"}, "bundles"),
        ({"bundles": ".."}, "bundles"),
        ({"bundles": "d\u00e9faut"}, "bundles"),  # letters outside [A-Za-z0-9._-]
        ({"log_format": "xml"}, "log_format"),
        ({"tls_cert_file": "cert.pem"}, "tls_key_file"),
        ({"tls_client_ca_file": "ca.pem"}, "tls_client_ca_file"),
        ({"host": "10.0.0.5"}, "host"),
        ({"nonsense": "1"}, "nonsense"),
    ],
)
def test_bad_values_name_the_field(overrides: dict[str, str], field: str) -> None:
    with pytest.raises(ParameterError) as info:
        ServerConfig.from_sources(overrides=overrides)
    assert info.value.field == field


def test_bad_file(tmp_path: Path) -> None:
    f = tmp_path / "server.toml"
    f.write_text("[server]\nmax_sesions = 3\n")
    with pytest.raises(ParameterError) as info:
        ServerConfig.from_sources(file=f)
    assert info.value.field == "max_sesions"
    with pytest.raises(ParameterError):
        ServerConfig.from_sources(file=tmp_path / "missing.toml")


def test_serve_command_has_a_flag_per_option() -> None:
    args = build_parser().parse_args(["serve", "--port", "0", "--max-sessions", "5", "--insecure"])
    assert (args.port, args.max_sessions, args.insecure) == ("0", "5", "true")
    assert args.func.__module__ == "helpcue.commands.serve"
