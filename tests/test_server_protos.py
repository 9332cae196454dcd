"""The committed generated code is what scripts/gen_protos makes of protos/, and the protos
follow the house rules (versioned package, enums from *_UNSPECIFIED = 0)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from google.protobuf import descriptor_pb2
from helpcue.proto import helpcue_pb2
from server_testing import REPO

GENERATED = (REPO / "server" / "helpcue" / "proto", REPO / "clients" / "python" / "helpcue_client" / "proto")


def test_generated_code_is_fresh(tmp_path: Path) -> None:
    server_out, client_out = tmp_path / "server", tmp_path / "client"
    subprocess.run([sys.executable, str(REPO / "scripts" / "gen_protos"), "--server-out", str(server_out),
                    "--client-out", str(client_out)], check=True, capture_output=True)
    for committed, fresh in zip(GENERATED, (server_out, client_out), strict=True):
        names = sorted(p.name for p in fresh.iterdir() if p.is_file())
        assert names == sorted(p.name for p in committed.iterdir() if p.is_file() and p.suffix in (".py", ".pyi"))
        for name in names:
            stale = f"{committed / name} is stale: run scripts/gen_protos"
            assert (committed / name).read_text() == (fresh / name).read_text(), stale


def test_proto_conventions() -> None:
    fd = descriptor_pb2.FileDescriptorProto()
    helpcue_pb2.DESCRIPTOR.CopyToProto(fd)
    assert fd.package == "helpcue.v1"
    for enum in fd.enum_type:
        first = enum.value[0]
        assert first.number == 0 and first.name.endswith("_UNSPECIFIED"), enum.name
    messages = {m.name: m for m in fd.message_type}
    kinds = {f.name for f in messages["ClientMessage"].field if f.HasField("oneof_index")}
    assert kinds == {"config", "video_frame", "gaze_sample", "gaze_samples", "audio_chunk", "utterance", "robot_speech",
                     "end"}
    for name in ("VideoFrame", "GazeSample", "AudioChunk"):
        assert "capture_time_s" in {f.name for f in messages[name].field}
    # Times, angles, rates and sizes carry their unit in the name.
    for msg in fd.message_type:
        for f in msg.field:
            if any(w in f.name for w in ("time", "angle", "rate", "offset", "budget", "latency", "timeout")):
                assert f.name.endswith(("_s", "_rad", "_hz", "_px")), f"{msg.name}.{f.name}"
