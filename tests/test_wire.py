"""The untrusted direction of the wire: however a message is crafted, reading it raises WireError
naming the problem, nothing else (no RecursionError, OverflowError, UnicodeError escapes)."""

import json
import socket
import threading

import pytest

from dgbench.isolation.wire import _HEADER, MAX_DEPTH, MAX_REPLY, Channel, WireError, number, parse_untrusted, text


def _receive(raw: bytes, kind: bytes = b"J"):
    """What the driver's side reads when the agent's side writes one frame of `raw`."""
    mine, theirs = socket.socketpair()
    sender = threading.Thread(target=lambda: theirs.sendall(_HEADER.pack(kind, len(raw)) + raw), daemon=True)
    sender.start()  # a thread: a frame larger than the socket's buffer must not block the test
    try:
        return Channel(mine, timeout=5).recv_untrusted()
    finally:
        mine.close()
        theirs.close()


def _nested(n: int, open_: bytes = b"[", close: bytes = b"]") -> bytes:
    return b'{"op":"act","x":' + open_ * n + close * n + b"}"


CRAFTED = {  # name -> (message body, what the WireError must say)
    "arrays nested past the recursion limit": (_nested(30_000), "nested 30001 deep"),
    "objects nested past the recursion limit": (b'{"op":"act","x":' + b'{"a":' * 5_000 + b"1" + b"}" * 5_001, "nested 5001 deep"),
    "nested one past the protocol's bound": (_nested(MAX_DEPTH), f"nested {MAX_DEPTH + 1} deep"),
    "an integer past Python's digit limit": (b'{"op":"act","x":' + b"9" * 5_000 + b"}", "an integer of 5000 digits"),
    "an integer too large for a float": (b'{"op":"tool","name":"predict","args":[' + b"9" * 400 + b"]}", "an integer of 400 digits"),
    "a negative integer beyond 64 bits": (b'{"op":"act","x":-' + b"1" * 25 + b"}", "an integer of 25 digits"),
    "a float that overflows": (b'{"op":"tool","name":"plan","args":[1e999,1.0]}', "1e999 is too large for a float"),
    "a float with 400 integer digits": (b'{"op":"act","x":' + b"1" * 400 + b".5}", "too large for a float"),
    "NaN": (b'{"op":"act","x":NaN}', "NaN is not a number"),
    "Infinity": (b'{"op":"act","x":-Infinity}', "-Infinity is not a number"),
    "invalid UTF-8": (b'{"op":"\xff\xfe"}', "not UTF-8"),
    "UTF-16 (json.loads would guess it)": ('{"op":"act"}'.encode("utf-16"), "not UTF-8"),
    "a byte-order mark": (b'\xef\xbb\xbf{"op":"act"}', "BOM"),
    "a lone surrogate": (b'{"op":"agent_error","message":"a\\ud800b"}', "lone surrogate"),
    "a lone low surrogate in a nested list": (b'{"op":"tool","args":[["\\udc00"]]}', "lone surrogate"),
    "a repeated key": (b'{"op":"action","op":"agent_error"}', "the key 'op' is repeated"),
    "not JSON": (b'{"op":', "not JSON"),
    "empty": (b"", "not JSON"),
    "not an object": (b"[1,2]", "without an 'op'"),
    "an op that is not text": (b'{"op":1}', "without an 'op'"),
}


@pytest.mark.parametrize("name", list(CRAFTED))
def test_every_crafted_message_ends_as_a_wire_error_naming_it(name):
    raw, match = CRAFTED[name]
    with pytest.raises(WireError, match=match.replace("(", r"\(")) as e:
        _receive(raw)
    assert type(e.value) is WireError and e.value.__cause__ is None
    with pytest.raises(WireError, match=match.replace("(", r"\(")):
        parse_untrusted(raw)


def test_frames_the_protocol_does_not_allow():
    with pytest.raises(WireError, match=r"kind b'P'"):
        _receive(b"\x80\x04cos\nsystem\n.", kind=b"P")  # a pickle is never read from the agent
    with pytest.raises(WireError, match=f"{MAX_REPLY + 1} bytes"):
        _receive(b'{"op":"' + b"a" * (MAX_REPLY - 8) + b'"}')  # refused from its header, before its body is read


def test_what_the_protocol_sends_still_reads_back():
    messages = [
        {"op": "action", "look_ahead": 1.2345678901234567, "time_budget": 0.2},
        {"op": "tool", "name": "predict_many", "args": [[0.1 * i for i in range(4096)]]},
        {"op": "tool", "name": "grasp_ik", "args": [[0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0]]},
        {"op": "forked", "pid": 2**31 - 1, "big": -(2**63), "tiny": 5e-324, "large": 1.7976931348623157e308},
        {"op": "raised", "message": 'act() raised ValueError: "[{" \\ud800 \U0001F600 (f.py:3)'},  # brackets, escapes in text
        {"op": "listed", "agents": [{"name": "a", "params": [["x", "float", None]]}]},
    ]
    for m in messages:
        assert _receive(json.dumps(m, allow_nan=False, separators=(",", ":")).encode()) == m
    deepest = b'{"op":"a","x":' + b"[" * (MAX_DEPTH - 1) + b"]" * (MAX_DEPTH - 1) + b"}"  # MAX_DEPTH deep
    assert parse_untrusted(deepest)["op"] == "a"


def test_field_readers_refuse_what_is_not_a_finite_number_or_text():
    for bad in (10**400, float("nan"), float("inf"), True, "1", None, [1.0]):
        with pytest.raises(WireError, match="not a finite number"):
            number({"x": bad}, "x")
    assert number({"x": 2**62}, "x") == float(2**62)
    with pytest.raises(WireError, match="not text"):
        text({"x": 5}, "x")
    assert text({"x": "a" * 10}, "x", limit=3) == "aaa"


def test_the_depth_bound_is_checked_before_parsing_and_costs_nothing_on_flat_messages(monkeypatch):
    import dgbench.isolation.wire as wire

    calls = []
    monkeypatch.setattr(wire.json, "loads", lambda *a, **k: calls.append(1))
    with pytest.raises(WireError, match="nested"):
        wire.parse_untrusted(_nested(10_000))
    assert calls == []  # refused without the parser ever seeing it
    assert wire._depth(b'{"op":"action","look_ahead":1.0}') == 0  # few brackets: not scanned
    assert wire._depth(b'{"t":"' + b"[" * 100 + b'","x":[[1]]}') == 3  # brackets in text do not nest
    assert wire._depth(b'{"t":"\\"' + b"[" * 100 + b'","x":' + b"[" * 40 + b"]" * 40 + b"}") == 41

