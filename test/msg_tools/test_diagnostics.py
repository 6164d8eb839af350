"""The /diagnostics names and value formats shared by the nodes and their readers."""

from __future__ import annotations

import pytest

from msg_tools.diagnostics import (
    COUNT_PREFIX,
    count_key,
    diagnostic_value,
    parse_bool,
    topic_of_count_key,
)


@pytest.mark.parametrize("value", [True, False])
def test_a_boolean_is_written_lowercase_and_read_back(value: bool) -> None:
    text = diagnostic_value(value)
    assert text == str(value).lower()
    assert parse_bool(text) is value


def test_other_values_are_str() -> None:
    assert diagnostic_value(3) == "3"
    assert diagnostic_value("1.250") == "1.250"
    assert diagnostic_value("") == ""


@pytest.mark.parametrize(("text", "expected"), [
    ("true", True), ("True", True), (" yes ", True), ("1", True),
    ("false", False), ("False", False), ("no", False), ("0", False),
    ("", None), ("maybe", None),
])  # fmt: skip
def test_parse_bool(text: str, expected: bool | None) -> None:
    assert parse_bool(text) is expected


def test_count_keys_round_trip() -> None:
    key = count_key("/joint_states")
    assert key == "count /joint_states" and key.startswith(COUNT_PREFIX)
    assert topic_of_count_key(key) == "/joint_states"
    assert topic_of_count_key("messages") is None
