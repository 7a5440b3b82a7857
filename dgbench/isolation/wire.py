"""Messages between the episode and the agent's process: length-prefixed frames on a socket.

The two directions are not trusted alike. What the episode sends (observations, tool results)
is pickled: the agent's process may unpickle it, it comes from the benchmark. What comes back
from the agent is untrusted, so it is JSON of plain numbers and text, never a pickle (unpickling
it would run the agent's code inside the simulator), at most `MAX_REPLY` bytes, and checked
field by field by whoever reads it.
"""

from __future__ import annotations

import json
import math
import pickle
import select
import socket
import struct
import time

MAX_REPLY = 1 << 16  # bytes of one message from the agent: an action, a tool call or an error
_HEADER = struct.Struct("<cI")  # kind (b"J" json, b"P" pickle), length


class WireError(Exception):
    """The other side closed, timed out, or sent what the protocol does not allow."""


class Timeout(WireError):
    pass


def _send(sock: socket.socket, kind: bytes, body: bytes) -> None:
    try:
        sock.sendall(_HEADER.pack(kind, len(body)) + body)
    except OSError as e:
        raise WireError(f"the other side is gone ({e.strerror or e})") from None


def send_json(sock: socket.socket, message: dict) -> None:
    _send(sock, b"J", json.dumps(message, allow_nan=False, separators=(",", ":")).encode())


def send_pickle(sock: socket.socket, message: object) -> None:
    """Benchmark -> agent only."""
    _send(sock, b"P", pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))


def _read_exactly(sock: socket.socket, n: int, deadline: float | None) -> bytes:
    chunks, got = [], 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([sock], [], [], left)[0]:
                raise Timeout("no answer in time")
        try:
            chunk = sock.recv(min(n - got, 1 << 20))
        except OSError as e:
            raise WireError(f"the other side is gone ({e.strerror or e})") from None
        if not chunk:
            raise WireError("the other side closed the connection")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def recv_untrusted(sock: socket.socket, timeout: float | None = None) -> dict:
    """One JSON object from the agent's side (WireError if it is anything else or too long)."""
    deadline = None if timeout is None else time.monotonic() + timeout
    kind, length = _HEADER.unpack(_read_exactly(sock, _HEADER.size, deadline))
    if kind != b"J" or length > MAX_REPLY:
        raise WireError(f"a message the protocol does not allow (kind {kind!r}, {length} bytes)")
    try:
        message = json.loads(_read_exactly(sock, length, deadline), parse_constant=_no_constant)
    except (ValueError, UnicodeDecodeError) as e:
        raise WireError(f"a message that is not JSON ({e})") from None
    if not isinstance(message, dict) or not isinstance(message.get("op"), str):
        raise WireError("a message without an 'op'")
    return message


def recv_trusted(sock: socket.socket) -> object:
    """One message from the benchmark's side (the agent's process reads these)."""
    kind, length = _HEADER.unpack(_read_exactly(sock, _HEADER.size, None))
    body = _read_exactly(sock, length, None)
    return pickle.loads(body) if kind == b"P" else json.loads(body)


def _no_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def number(message: dict, key: str) -> float:
    """A finite float field of an untrusted message (bools are not numbers here)."""
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WireError(f"field {key!r} is not a finite number: {value!r}"[:200])
    return float(value)


def text(message: dict, key: str, limit: int = 4000) -> str:
    value = message.get(key)
    if not isinstance(value, str):
        raise WireError(f"field {key!r} is not text")
    return value[:limit]
