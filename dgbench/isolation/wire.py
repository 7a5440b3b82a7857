"""Messages between the episode and the agent's process: length-prefixed frames on a socket.

The two directions are not trusted alike. What the episode sends (observations, tool results)
is pickled: the agent's process may unpickle it, it comes from the benchmark. What comes back
from the agent is untrusted, so it is JSON of plain numbers and text, never a pickle (unpickling
it would run the agent's code inside the simulator), at most `MAX_REPLY` bytes, and checked
field by field by whoever reads it.

However an untrusted message is crafted, reading it raises nothing but `WireError`: it must be
UTF-8, nested at most `MAX_DEPTH` deep (checked before parsing, so no `RecursionError`), its
integers within 64 bits (no `OverflowError` where a tool converts one to a float), its numbers
finite (no NaN, Infinity or 1e999), its keys not repeated, its text valid Unicode.
"""

from __future__ import annotations

import json
import math
import pickle
import re
import socket
import struct

MAX_REPLY = 1 << 16  # bytes of one message from the agent: an action, a tool call or an error
MAX_DEPTH = 32  # arrays and objects nested in one message from the agent (the protocol's deepest, "listed": 4)
_MAX_DIGITS = 19  # an integer's digits: 64-bit integers only
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')  # a JSON string literal: brackets inside do not nest
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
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
        return parse_untrusted(body)

    def recv_trusted(self) -> object:
        """One message from the benchmark's side (the agent's process reads these)."""
        kind, body = self._frame(untrusted=False)
        return pickle.loads(body) if kind == b"P" else json.loads(body)


def parse_untrusted(body: bytes) -> dict:
    """One untrusted message's body as a dict with a text 'op'; WireError naming what is wrong."""
    try:
        source = body.decode("utf-8")  # strictly: no UTF-16 or UTF-32 guessed, no byte-order mark
    except UnicodeDecodeError as e:
        raise WireError(f"a message that is not UTF-8 ({e})") from None
    depth = _depth(body)
    if depth > MAX_DEPTH:
        raise WireError(f"a message nested {depth} deep, the protocol allows {MAX_DEPTH}")
    try:  # the hooks cost 0.3 us on an action, 0.08 us a number in a tool call's long list
        message = json.loads(source, parse_constant=_no_constant, parse_int=_int, parse_float=_float, object_pairs_hook=_object)
    except _Refused as e:
        raise WireError(f"a message the protocol does not allow: {e}") from None
    except (ValueError, RecursionError) as e:  # RecursionError: only if MAX_DEPTH outgrew the stack
        raise WireError(f"a message that is not JSON ({e})") from None
    if (b"\\ud" in body or b"\\uD" in body) and not _encodable(message):
        raise WireError("a message the protocol does not allow: text with a lone surrogate (\\ud800-\\udfff unpaired), which no file or terminal can take")
    if not isinstance(message, dict) or not isinstance(message.get("op"), str):
        raise WireError("a message without an 'op'")
    return message


def _encodable(message) -> bool:
    """Whether every text in a parsed message is valid Unicode (JSON's escapes let a surrogate
    through alone; strict UTF-8 input cannot hold one, so only a message with such an escape is
    checked)."""
    try:
        json.dumps(message, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _depth(body: bytes) -> int:
    """How deep arrays and objects nest in a JSON text (over-counted only in text that is not JSON).

    Linear; a message with few brackets (every message of the protocol) is not scanned at all."""
    if body.count(b"[") + body.count(b"{") <= MAX_DEPTH:
        return 0
    depth = deepest = 0
    for c in _STRING.sub(b"", body).translate(None, _NOT_BRACKETS):
        depth += 1 if c in b"[{" else -1
        deepest = max(deepest, depth)
    return deepest


class _Refused(ValueError):
    """Valid JSON the protocol does not allow (raised inside the parser's hooks)."""


def _no_constant(name: str):
    raise _Refused(f"{name} is not a number (JSON has no NaN or Infinity)")


def _int(literal: str) -> int:
    if len(literal.lstrip("-")) > _MAX_DIGITS:
        raise _Refused(f"an integer of {len(literal.lstrip('-'))} digits ({literal[:20]}...), at most {_MAX_DIGITS}")
    return int(literal)


def _float(literal: str) -> float:
    value = float(literal)
    if not math.isfinite(value):
        raise _Refused(f"the number {literal[:20]}{'...' if len(literal) > 20 else ''} is too large for a float")
    return value


def _object(pairs: list[tuple[str, object]]) -> dict:
    message = dict(pairs)
    if len(message) != len(pairs):
        repeated = next(k for i, (k, _) in enumerate(pairs) if any(k == j for j, _ in pairs[:i]))
        raise _Refused(f"the key {repeated[:40]!r} is repeated")
    return message


def number(message: dict, key: str) -> float:
    """A finite float field of an untrusted message (bools are not numbers here)."""
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or abs(value) > 1e308 or not math.isfinite(value):
        raise WireError(f"field {key!r} is not a finite number: {str(value)[:100]}")
    return float(value)


def text(message: dict, key: str, limit: int = 4000) -> str:
    """A text field of an untrusted message, at most `limit` characters."""
    value = message.get(key)
    if not isinstance(value, str):
        raise WireError(f"field {key!r} is not text")
    return value[:limit]
