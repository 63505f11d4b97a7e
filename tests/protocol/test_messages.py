"""The zenoh payloads: every verb's request validated, every refusal saying what and why."""

from __future__ import annotations

import pytest

from protocol import messages as m


def test_every_verb_accepts_an_empty_payload_or_says_what_is_missing() -> None:
    for verb in m.REQUESTS:
        if verb in ("teach", "position", "move"):
            with pytest.raises(ValueError, match=f"^{verb}: "):
                m.parse_request(verb, b"")
        else:
            assert m.parse_request(verb, b"") == m.REQUESTS[verb]()


@pytest.mark.parametrize(("verb", "payload", "says"), [
    ("teach", b"{", "Invalid JSON"),
    ("teach", b"[]", "Input should be an object"),
    ("teach", b'{"name": ""}', "String should match pattern"),
    ("teach", b'{"name": "a/b"}', "String should match pattern"),
    ("teach", b'{"name": ".."}', "String should match pattern"),
    ("teach", b'{"name": ".hidden"}', "String should match pattern"),
    ("position", b'{"goal": "d=0.5"}', "missing slant"),
    ("position", b'{"goal": "d=0.5,slant=10,yaw=3"}', "unknown key 'yaw'"),
    ("position", b'{"goal": 5}', "Input should be a valid string"),
    ("position", b'{"goal": "x", "duration": "long"}', "valid number"),
    ("move", b"{}", "exactly one of"),
    ("status", b'{"verbose": true}', "Extra inputs are not permitted"),
    ("nope", b"{}", "unknown verb 'nope'"),
])
def test_bad_requests_are_refused_with_the_field_and_why(verb: str, payload: bytes, says: str) -> None:
    with pytest.raises(ValueError) as err:
        m.parse_request(verb, payload)
    assert says in str(err.value)


def test_a_view_goal_parses_and_a_name_does_not() -> None:
    view = m.parse_request("position", b'{"goal": "d=0.6,slant=20,tilt=90"}').view()
    assert view is not None and (view.d, view.slant, view.tilt, view.roll) == (0.6, 20.0, 90.0, 0.0)
    assert m.parse_request("position", b'{"goal": "book-goal"}').view() is None


def test_keys_live_under_the_robot_id() -> None:
    assert m.state_key("arm1") == "contour/arm1/state"
    assert m.command_key("arm1", "teach") == "contour/arm1/cmd/teach"
    assert m.liveliness_key("arm1") == "contour/arm1"
