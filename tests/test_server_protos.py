"""The committed generated code is what scripts/gen_protos makes of protos/, and the protos
(helpcue.proto and model_admin.proto) follow the house rules (versioned package, enums
from *_UNSPECIFIED = 0 with the enum's prefix, units in field names)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor
from helpcue.proto import helpcue_pb2, model_admin_pb2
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


def _descriptor(module: FileDescriptor) -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto()
    module.CopyToProto(fd)
    return fd


def test_client_message_kinds() -> None:
    messages = {m.name: m for m in _descriptor(helpcue_pb2.DESCRIPTOR).message_type}
    kinds = {f.name for f in messages["ClientMessage"].field if f.HasField("oneof_index")}
    assert kinds == {"config", "video_frame", "gaze_sample", "gaze_samples", "audio_chunk", "utterance", "robot_speech",
                     "end", "migrate"}
    for name in ("VideoFrame", "GazeSample", "AudioChunk"):
        assert "capture_time_s" in {f.name for f in messages[name].field}


@pytest.mark.parametrize("module", [helpcue_pb2.DESCRIPTOR, model_admin_pb2.DESCRIPTOR], ids=["helpcue", "model_admin"])
def test_proto_conventions(module: FileDescriptor) -> None:
    fd = _descriptor(module)
    assert fd.package == "helpcue.v1"
    for enum in fd.enum_type:
        first = enum.value[0]
        assert first.number == 0 and first.name.endswith("_UNSPECIFIED"), enum.name
        assert all(v.name.startswith(first.name.removesuffix("UNSPECIFIED")) for v in enum.value), enum.name
    # Times, angles, rates and sizes carry their unit in the name (words of the name, so
    # that "migrate" is no rate).
    units = {"time", "angle", "rate", "offset", "budget", "latency", "timeout"}
    for msg in fd.message_type:
        for f in msg.field:
            if units & set(f.name.split("_")):
                assert f.name.endswith(("_s", "_rad", "_hz", "_px")), f"{msg.name}.{f.name}"
