"""``/recorder/counts``: how many messages the recorder has written, per topic.

std_msgs/String holding one JSON object ``{"/topic": count, ...}`` (every count a whole number
>= 0), published by `apc_record` with its /diagnostics (``--diagnostics-period``); `apc_bringup`
reads it to know when the bag holds every step of a run. Programs read this topic; the
``count <topic>`` values on /diagnostics are the same numbers for a person (rqt).
"""

from __future__ import annotations

import json
from collections.abc import Mapping

TOPIC = "/recorder/counts"


def counts_to_json(counts: Mapping[str, int]) -> str:
    """The message's text for ``counts`` {topic: messages written}."""
    return json.dumps({str(t): int(n) for t, n in sorted(counts.items())}, separators=(",", ":"))


def counts_from_json(text: str) -> dict[str, int]:
    """{topic: count} from the message's text.

    Raises:
        ValueError: not a JSON object of topic names to whole numbers >= 0 (says which entry).
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"recorder counts are not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"recorder counts must be a JSON object, got {type(data).__name__}")
    for topic, n in data.items():
        if not topic.startswith("/") or isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"recorder counts: {topic!r}: {n!r} is not a topic and a count >= 0")
    return data
