"""A minimal Python client of viser's websocket (the wire format of the pinned viser 1.1.1), for tests:
it connects as a browser would and decodes what the server sends (zstd-compressed msgpack, with
numpy arrays appended raw after it, 8-byte aligned)."""

from __future__ import annotations

import time
from typing import Any

import msgspec.msgpack
import viser
import websockets.sync.client
import zstandard


def decode(raw: bytes) -> list[dict]:
    """The messages of one websocket frame, binary placeholders replaced by their bytes."""
    inner_len = int.from_bytes(raw[0:8], "little")
    compressed_len = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed_len], max_output_size=inner_len)
    payload = msgspec.msgpack.decode(inner)
    offset, buffers = 16 + compressed_len, []
    for length in payload["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(raw[offset : offset + length])
        offset += length

    def fill(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return buffers[value["__binary_index"]]
            return {k: fill(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [fill(v) for v in value]
        return value

    return [fill(m) for m in payload["messages"]]


def splat_counts(url: str, names: set[str], timeout: float = 60.0) -> dict[str, int]:
    """Connect to the viser server at ``ws://…`` ``url`` and read messages until every splat node of
    ``names`` has arrived with a non-empty buffer; returns each node's Gaussian count (32 bytes each),
    as its latest message left it."""
    counts: dict[str, int] = {}
    deadline = time.monotonic() + timeout
    protocol = f"viser-v{viser.__version__}"
    with websockets.sync.client.connect(url, subprotocols=[protocol], max_size=None, open_timeout=timeout) as ws:
        while time.monotonic() < deadline:
            try:
                raw = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            for message in decode(raw):
                name = message.get("name")
                fields = message.get("props") or message.get("updates") or {}
                if name in names and isinstance(fields, dict) and isinstance(fields.get("buffer"), bytes):
                    counts[name] = len(fields["buffer"]) // 32
            if names <= counts.keys() and all(counts.values()):
                break
    return counts
