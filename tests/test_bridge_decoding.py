"""Strict decoding edges of the robot protocol (docs/protocol.md §1), over real loopback sockets."""

from __future__ import annotations

import pytest

from test_bridge import Raw
from vcskill.bridge.protocol import ProtocolError, decode
from vcskill.bridge.server import SimServer

MAX_NESTING = 32  # docs/protocol.md §1
BIG = "9" * 401  # a 401-digit integer: far beyond the largest double (~1.8e308)


@pytest.fixture(scope="module")
def greeted():
    with SimServer(port=0) as server:
        raw = Raw(server.address)
        raw.hello()
        yield raw
        raw.close()


def ask(raw: Raw, line: str) -> dict:
    assert raw.send(line.encode() + b"\n")
    return raw.read()


@pytest.mark.parametrize("line", [
    '{"type":"ping","ignored":' + BIG + '}',
    '{"type":"ping","ignored":-' + BIG + '}',
    '{"type":"step","action":[' + BIG + ',0,0,0,0,0]}',
    '{"type":"reset","options":{"angle_deg":' + BIG + '}}',
    '{"type":"reset","seed":' + BIG + '}',
    '{"type":"ping","ignored":' + "2" * 309 + '}',  # 309 digits: just above the largest double
])
def test_an_integer_that_overflows_a_double_is_bad_json_wherever_it_is(greeted, line):
    reply = ask(greeted, line)
    assert reply["code"] == "bad_json" and not reply["fatal"] and "overflows a double" in reply["message"], reply
    # the same number written as a float was already refused the same way
    assert ask(greeted, line.replace(BIG, BIG + ".0"))["code"] == "bad_json"


def test_large_integers_that_fit_a_double_are_accepted(greeted):
    assert ask(greeted, '{"type":"ping","ignored":' + "1" + "0" * 308 + ',"id":7}') == {
        "type": "pong", "id": 7, "armed": False, "episode_active": False}
    assert decode(('{"a":' + "1" * 309 + '}').encode())["a"] == int("1" * 309)  # 1.1e308 fits


def test_nesting_depth_limit(greeted):
    def nested(levels: int) -> str:  # the request object is level 1
        inner = levels - 1
        return '{"type":"ping","pad":' + "[" * inner + "]" * inner + ',"id":1}'

    assert ask(greeted, nested(MAX_NESTING))["type"] == "pong"
    reply = ask(greeted, nested(MAX_NESTING + 1))
    assert reply["code"] == "bad_json" and "nested deeper" in reply["message"]
    reply = ask(greeted, nested(20000))  # beyond Python's recursion limit: still a typed error
    assert reply["code"] == "bad_json"
    assert ask(greeted, '{"type":"ping","pad":"' + "[" * 100 + '"}')["type"] == "pong"  # brackets in a string


def test_bom_surrogates_and_missing_id(greeted):
    assert greeted.send(b'\xef\xbb\xbf{"type":"ping"}\n')
    reply = greeted.read()
    assert reply["code"] == "bad_json" and "BOM" in reply["message"]
    # a lone surrogate *escape* is valid JSON text: accepted in an ignored field
    assert ask(greeted, '{"type":"ping","note":"\\ud800","id":2}')["type"] == "pong"
    # an encoded surrogate is not UTF-8
    assert greeted.send(b'{"type":"ping","note":"\xed\xa0\x80"}\n')
    assert greeted.read()["code"] == "bad_json"
    # a request without an id gets a reply with "id": null (the key is always there)
    reply = ask(greeted, '{"type":"ping"}')
    assert "id" in reply and reply["id"] is None


def test_decode_unit_cases():
    for line in (b'{"a":' + BIG.encode() + b'}', b'\xef\xbb\xbf{}'):
        with pytest.raises(ProtocolError) as info:
            decode(line)
        assert info.value.code == "bad_json"
