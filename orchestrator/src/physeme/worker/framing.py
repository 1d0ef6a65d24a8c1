"""The protobuf delimited format: a varint byte count, then the message bytes.

Mirrors ``workers/include/physeme/io/delimited.h``; both sides are tested
against each other through the real worker binary.
"""

from __future__ import annotations

from typing import BinaryIO


class FrameError(Exception):
    """A frame could not be read; ``truncated`` tells an early end of stream."""

    def __init__(self, message: str, truncated: bool) -> None:
        super().__init__(message)
        self.truncated = truncated


def encode_varint(value: int) -> bytes:
    """Base-128 varint of a non-negative integer (1 to 10 bytes)."""
    if value < 0:
        raise ValueError("varint of a negative number")
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def encode_frame(payload: bytes) -> bytes:
    """One frame: varint(len(payload)) + payload."""
    return encode_varint(len(payload)) + payload


def _read_exactly(stream: BinaryIO, size: int) -> bytes:
    chunks: list[bytes] = []
    remaining = size
    while remaining:
        chunk = stream.read(min(remaining, 1 << 20))
        if not chunk:
            break
        chunks.append(chunk)
        remaining -= len(chunk)
    return b"".join(chunks)


def read_frame(stream: BinaryIO, max_bytes: int) -> bytes | None:
    """Reads one frame; None at a clean end of stream.

    Raises:
        FrameError: the stream ended inside a frame, the prefix is not a
            varint, or it announces more than ``max_bytes`` (checked before
            reading or allocating the payload).
    """
    length = 0
    shift = 0
    for count in range(11):
        byte = stream.read(1)
        if not byte:
            if count == 0:
                return None
            raise FrameError("stream ended inside a length prefix", truncated=True)
        if count == 10:
            raise FrameError("length prefix longer than 10 bytes", truncated=False)
        length |= (byte[0] & 0x7F) << shift
        shift += 7
        if not byte[0] & 0x80:
            break
    if length > max_bytes:
        raise FrameError(f"frame announces {length} bytes; the limit is {max_bytes}", False)
    payload = _read_exactly(stream, length)
    if len(payload) != length:
        raise FrameError(
            f"stream ended after {len(payload)} of {length} payload bytes", truncated=True
        )
    return payload
