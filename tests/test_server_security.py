"""TLS, client certificates, bearer-token scopes and the bind rule, with certificates made
at test time by the openssl program."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2
from helpcue.errors import ParameterError
from helpcue.server.config import ServerConfig
from helpcue.server.transport.security import load_tokens, required_scope
from helpcue_client import ConnectOptions
from helpcue_client import messages as m
from server_testing import RunningServer, estimates_of, health_stub, run_session, status_of

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None,
                                reason="needs the openssl program (scripts/setup installs it when run as root)")

ROBOT = "robot-token-0123456789abcdef"
ADMIN = "admin-token-0123456789abcdef"


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _key_and_cert(d: Path, name: str, cn: str, ext: str | None) -> None:
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key",
             "-out", f"{name}.csr", "-subj", f"/CN={cn}", cwd=d)
    extra = ["-extfile", f"{name}.ext"] if ext else []
    if ext:
        (d / f"{name}.ext").write_text(ext)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", f"{name}.pem", "-days", "1", *extra, cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
             "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=helpcue test CA", cwd=d)
    _key_and_cert(d, "server", "localhost", "subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _key_and_cert(d, "client", "robot-7", "extendedKeyUsage=clientAuth\n")
    tokens = d / "tokens"
    tokens.write_text(f"# test tokens\n{ROBOT} robot robot-7\n{ADMIN} admin ops\n")
    tokens.chmod(0o600)
    return d


@pytest.fixture(scope="module")
def tls_server(pki: Path, default_bundle_dir: object) -> Iterator[RunningServer]:
    cfg = ServerConfig(port=0, metrics_port=None, tls_cert_file=pki / "server.pem", tls_key_file=pki / "server.key",
                       tokens_file=pki / "tokens")
    with RunningServer(cfg) as s:
        yield s


def options(pki: Path, token: str | None, **kw: object) -> ConnectOptions:
    return ConnectOptions(token=token, ca_file=pki / "ca.pem", **kw)  # type: ignore[arg-type]


def test_tls_with_a_robot_token(tls_server: RunningServer, pki: Path) -> None:
    with tls_server.client(options(pki, ROBOT)) as c:
        out = run_session(c, m.session_config(), [m.gaze_sample(i / 30, 0.0, 0.3) for i in range(60)])
        assert estimates_of(out)
        assert 0.0 <= c.score_utterance("help me") <= 1.0


@pytest.mark.parametrize(("token", "code"), [(None, grpc.StatusCode.UNAUTHENTICATED),
                                             ("not-a-known-token-at-all", grpc.StatusCode.UNAUTHENTICATED),
                                             (ADMIN, grpc.StatusCode.PERMISSION_DENIED)])
def test_token_scopes(tls_server: RunningServer, pki: Path, token: str | None, code: grpc.StatusCode) -> None:
    with tls_server.client(options(pki, token)) as c:
        got, _ = status_of(lambda: run_session(c, m.session_config(), []))
        assert got == code
        got, details = status_of(lambda: c.score_utterance("help"))
        assert got == code
        if code == grpc.StatusCode.PERMISSION_DENIED:
            assert "robot" in details and "ops" in details
        got, _ = status_of(lambda: c.get_session_state("x", "y"))
        assert got == code


def test_health_needs_no_token_and_plaintext_cannot_connect(tls_server: RunningServer, pki: Path) -> None:
    creds = grpc.ssl_channel_credentials(root_certificates=(pki / "ca.pem").read_bytes())
    with grpc.secure_channel(tls_server.target, creds) as ch:
        stub = health_stub(ch)
        assert stub.Check(health_pb2.HealthCheckRequest()).status == health_pb2.HealthCheckResponse.SERVING
    with tls_server.client(ConnectOptions(token=ROBOT)) as c:  # no TLS
        got, _ = status_of(lambda: c.score_utterance("help"))
        assert got == grpc.StatusCode.UNAVAILABLE


def test_client_certificates(pki: Path, default_bundle_dir: object) -> None:
    cfg = ServerConfig(port=0, metrics_port=None, tls_cert_file=pki / "server.pem", tls_key_file=pki / "server.key",
                       tls_client_ca_file=pki / "ca.pem", tokens_file=pki / "tokens")
    with RunningServer(cfg) as s:
        with s.client(options(pki, ROBOT)) as c:  # no client certificate: the handshake fails
            got, _ = status_of(lambda: c.score_utterance("help"))
            assert got == grpc.StatusCode.UNAVAILABLE
        opts = options(pki, ROBOT, client_cert_file=pki / "client.pem", client_key_file=pki / "client.key")
        with s.client(opts) as c:
            assert 0.0 <= c.score_utterance("help") <= 1.0


def test_bind_rule(pki: Path) -> None:
    with pytest.raises(ParameterError) as info:
        ServerConfig(host="0.0.0.0")
    assert info.value.field == "host" and "--insecure" in str(info.value)
    with pytest.raises(ParameterError):
        ServerConfig(host="0.0.0.0", tls_cert_file=pki / "server.pem", tls_key_file=pki / "server.key")
    ServerConfig(host="0.0.0.0", insecure=True)
    ServerConfig(host="0.0.0.0", tls_cert_file=pki / "server.pem", tls_key_file=pki / "server.key",
                 tokens_file=pki / "tokens")
    ServerConfig(host="::1")


def test_token_file_errors(tmp_path: Path) -> None:
    for text, what in (("short robot\n", "16"), (f"{ROBOT} pilot\n", "scopes"), ("# nothing\n", "no tokens")):
        f = tmp_path / "tokens"
        f.write_text(text)
        with pytest.raises(ParameterError) as info:
            load_tokens(f)
        assert what in str(info.value)
    f.write_text(f"{ROBOT} robot,admin both\n")
    table = load_tokens(f)
    found = table.lookup(ROBOT)
    assert found is not None and found.scopes == {"robot", "admin"} and found.name == "both"
    assert table.lookup(ROBOT + "x") is None


def test_method_scopes() -> None:
    assert required_scope("/helpcue.v1.NeedService/Session") == "robot"
    assert required_scope("/helpcue.v1.ModelAdmin/Reload") == "admin"
    assert required_scope("/grpc.health.v1.Health/Check") is None
    assert required_scope("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo") is None
