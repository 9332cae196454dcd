"""Messages of an MCAP file that was cut short (no footer, maybe a chunk cut in half).

A session recording whose process died, or whose disk filled, ends without its summary
and footer; :func:`read_cut_off` walks its records in file order and keeps every message
that is whole. :func:`helpcue.recordings.mcap.read_session_recording` falls back to it.
"""

from __future__ import annotations

import importlib
import io
import logging
import struct
from typing import Any

from helpcue.errors import InputError

__all__ = ["read_cut_off"]

logger = logging.getLogger(__name__)

_MAGIC = b"\x89MCAP0\r\n"
_CHANNEL, _MESSAGE, _CHUNK = 0x04, 0x05, 0x06  # MCAP record opcodes


def read_cut_off(data: bytes, name: str) -> list[tuple[str, int, bytes]]:
    """``(topic, sequence, data)`` of the messages in an MCAP file without a usable end.

    Walks the records in file order and stops at the first one that is cut off. A cut
    chunk is decompressed as far as its data goes (zstd decodes whole blocks, about
    128 KB of messages each) and its complete records are read.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel
    from mcap.records import Message as McapMessage

    if not data.startswith(_MAGIC):
        raise InputError("not a readable MCAP file (it does not start with the MCAP magic bytes)", field=name)
    topics: dict[int, str] = {}
    out: list[tuple[str, int, bytes]] = []

    def walk(buf: bytes, pos: int, top: bool) -> None:
        while pos + 9 <= len(buf):
            opcode, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
            body = buf[pos + 9 : pos + 9 + length]
            if opcode == _CHUNK and top:
                walk(_chunk_records(body), 0, False)
            elif len(body) == length and opcode == _CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(body)))
                topics[channel.id] = channel.topic
            elif len(body) == length and opcode == _MESSAGE:
                msg = McapMessage.read(ReadDataStream(io.BytesIO(body)), length)
                if msg.channel_id in topics:
                    out.append((topics[msg.channel_id], msg.sequence, msg.data))
            if len(body) < length:
                return
            pos += 9 + length

    walk(data, len(_MAGIC), True)
    return out


def _chunk_records(body: bytes) -> bytes:
    """The (possibly partial) records of an MCAP chunk record's content, decompressed."""
    head = 8 + 8 + 8 + 4  # start and end time, uncompressed size and CRC
    if len(body) < head + 4:
        return b""
    n = struct.unpack_from("<I", body, head)[0]
    compression = body[head + 4 : head + 4 + n].decode("utf-8", "replace")
    start = head + 4 + n + 8
    if len(body) < start:
        return b""
    length = struct.unpack_from("<Q", body, start - 8)[0]
    compressed = body[start : start + length]
    try:
        if compression == "zstd":
            zstd: Any = importlib.import_module("zstandard")
            return bytes(zstd.ZstdDecompressor().decompressobj().decompress(compressed))
        if compression == "lz4":
            lz4: Any = importlib.import_module("lz4.frame")
            return bytes(lz4.LZ4FrameDecompressor().decompress(compressed))
    except Exception as exc:  # a damaged or missing decompressor: the chunk is lost, earlier ones are kept
        logger.info("cannot decompress a %s chunk (%s)", compression, exc)
        return b""
    return compressed
