"""What the package's nodes write on /diagnostics: status names, keys and value formats, once.

Each node publishes one ``DiagnosticStatus`` a period, its values as strings, for a person (rqt,
the logs, the soak's summary) and for the tests that check a node's report. No program of the
package takes data out of it: what another process needs travels on a topic of its own
(``/recorder/counts``, ``/apc/ready``, ``/sim/fall``; docs/DESIGN.md).

Value formats: a boolean ``true`` / ``false`` (:func:`diagnostic_value`), a count ``str(n)``, a
time [s] with three decimals, a time not known ``""``. Every node of this package writes its
values through :func:`diagnostic_value`.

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
#: The controller: the last state was answered with the foot wrench of its own stamp (boolean).
WRENCH_READY = "wrench_ready"
#: The recorder: messages recorded on a topic, one key per topic (``count /joint_states``).
COUNT_PREFIX = "count "


def diagnostic_value(value: object) -> str:
    """A diagnostic value as published: booleans ``true`` / ``false``, anything else ``str()``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def count_key(topic: str) -> str:
    """The recorder's key for the message count of ``topic``."""
    return f"{COUNT_PREFIX}{topic}"

