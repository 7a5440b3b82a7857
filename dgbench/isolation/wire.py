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
import socket
import struct

MAX_REPLY = 1 << 16  # bytes of one message from the agent: an action, a tool call or an error
_HEADER = struct.Struct("<cI")  # kind (b"J" json, b"P" pickle), length


class WireError(Exception):
    """The other side closed, timed out, or sent what the protocol does not allow."""


class Timeout(WireError):
    pass


class Channel:
    """One end of the socket, framed and buffered (one ``recv`` usually reads a whole message).

    ``timeout``: seconds a read may wait for the other side (None: forever), `Timeout` after.
    """

    def __init__(self, sock: socket.socket, timeout: float | None = None):
        self.sock = sock
        self.buf = bytearray()
        sock.settimeout(timeout)  # once: switching modes per call costs system calls

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def _send(self, kind: bytes, body: bytes) -> None:
        try:
            self.sock.sendall(_HEADER.pack(kind, len(body)) + body)
        except socket.timeout:
            raise Timeout("the other side does not read") from None
        except OSError as e:
            raise WireError(f"the other side is gone ({e.strerror or e})") from None

    def send_json(self, message: dict) -> None:
        self._send(b"J", json.dumps(message, allow_nan=False, separators=(",", ":")).encode())

    def send_pickle(self, message: object) -> None:
        """Benchmark -> agent only."""
        self._send(b"P", pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))

    def _fill(self, n: int) -> None:
        while len(self.buf) < n:
            try:
                chunk = self.sock.recv(1 << 16)
            except socket.timeout:
                raise Timeout("no answer in time") from None
            except OSError as e:
                raise WireError(f"the other side is gone ({e.strerror or e})") from None
            if not chunk:
                raise WireError("the other side closed the connection")
            self.buf += chunk

    def _frame(self, untrusted: bool) -> tuple[bytes, bytes]:
        self._fill(_HEADER.size)
        kind, length = _HEADER.unpack_from(self.buf)
        if untrusted and (kind != b"J" or length > MAX_REPLY):
            raise WireError(f"a message the protocol does not allow (kind {kind!r}, {length} bytes)")
        end = _HEADER.size + length
        self._fill(end)
        body = bytes(self.buf[_HEADER.size:end])
        del self.buf[:end]
        return kind, body

    def recv_untrusted(self) -> dict:
        """One JSON object from the agent's side (WireError if it is anything else or too long)."""
        _, body = self._frame(untrusted=True)
        try:
            message = json.loads(body, parse_constant=_no_constant)
        except (ValueError, UnicodeDecodeError) as e:
            raise WireError(f"a message that is not JSON ({e})") from None
        if not isinstance(message, dict) or not isinstance(message.get("op"), str):
            raise WireError("a message without an 'op'")
        return message

    def recv_trusted(self) -> object:
        """One message from the benchmark's side (the agent's process reads these)."""
        kind, body = self._frame(untrusted=False)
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
