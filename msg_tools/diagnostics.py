"""The /diagnostics that other processes read: status names, keys and value formats, once.

Each node publishes one ``DiagnosticStatus`` a period, its values as strings. The names here are
the ones another process parses (``apc_bringup`` waits on the recorder's counts and the
controller's ``wrench_ready``; ``apc_report``, ``apc_sweep --verify-ros`` and the soak read the
sim's fall); the rest of a status is for people.

Value formats: a boolean ``true`` / ``false`` (:func:`diagnostic_value`), a count ``str(n)``, a
time [s] with three decimals, a time not known ``""``. Readers parse booleans with
:func:`parse_bool`, which also takes ``True`` / ``False`` (``str(bool)``, as other tools may
write them). Every node of this package writes its values through :func:`diagnostic_value`.

No ROS import: the messages are built by the nodes, this module only names their content.
"""

from __future__ import annotations

SIM_STATUS = "sim: simulator"
CONTROLLER_STATUS = "apc_controller"
DISTURBANCE_STATUS = "disturbance: pushes"
RECORDER_STATUS = "recorder: bag"

#: The sim: the robot fell (boolean), and when (sim time [s], ``""`` until it falls).
FALLEN = "fallen"
FALL_TIME = "fall_time [s]"
#: What a reader of other simulators' bags accepts as the fall time: any ``fall_time*`` key.
FALL_TIME_STEM = "fall_time"
#: The controller: the last state was answered with the foot wrench of its own stamp (boolean).
WRENCH_READY = "wrench_ready"
#: The recorder: messages recorded on a topic, one key per topic (``count /joint_states``).
COUNT_PREFIX = "count "

_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")


def diagnostic_value(value: object) -> str:
    """A diagnostic value as published: booleans ``true`` / ``false``, anything else ``str()``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def parse_bool(text: str) -> bool | None:
    """A boolean diagnostic value (``true`` / ``True`` / ``1`` / ``yes`` ...); None if not one."""
    word = text.strip().lower()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    return None


def count_key(topic: str) -> str:
    """The recorder's key for the message count of ``topic``."""
    return f"{COUNT_PREFIX}{topic}"


def topic_of_count_key(key: str) -> str | None:
    """The topic of a recorder count key, None for any other key."""
    return key[len(COUNT_PREFIX):] if key.startswith(COUNT_PREFIX) else None
