"""The /diagnostics names and value formats the nodes write (msg_tools.diagnostics)."""

from __future__ import annotations

import pytest

from msg_tools.diagnostics import COUNT_PREFIX, count_key, diagnostic_value


@pytest.mark.parametrize("value", [True, False])
def test_a_boolean_is_written_lowercase(value: bool) -> None:
    assert diagnostic_value(value) == str(value).lower()


def test_other_values_are_str() -> None:
    assert diagnostic_value(3) == "3"
    assert diagnostic_value("1.250") == "1.250"
    assert diagnostic_value("") == ""


def test_count_keys_name_the_topic() -> None:
    key = count_key("/joint_states")
    assert key == "count /joint_states" and key.startswith(COUNT_PREFIX)
