"""/recorder/counts' codec (msg_tools.recorder_counts): what apc_bringup reads of the recorder."""

from __future__ import annotations

import pytest

from msg_tools.recorder_counts import counts_from_json, counts_to_json


def test_counts_round_trip() -> None:
    counts = {"/joint_states": 10001, "/apc/active": 0, "/foot/wrench": 7}
    assert counts_from_json(counts_to_json(counts)) == counts


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("not json", "not JSON"),
        ("[1, 2]", "JSON object"),
        ('{"/a": -1}', "'/a': -1"),
        ('{"/a": 1.5}', "'/a': 1.5"),
        ('{"/a": true}', "'/a': True"),
        ('{"a": 1}', "'a': 1"),
    ],
)
def test_malformed_counts_are_refused_naming_the_entry(text: str, says: str) -> None:
    with pytest.raises(ValueError, match=says.replace("[", r"\[")):
        counts_from_json(text)
