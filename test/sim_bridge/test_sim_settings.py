"""The sim node's ROS-free interface pieces: the ~/set_pause answer, read back by apc_bringup."""

import pytest

from sim_bridge.sim_settings import pause_answer, paused_stamp_ns


@pytest.mark.parametrize(("paused", "stamp"), [(True, 0), (True, 313_000_000), (False, 10**13)])
def test_the_pause_answer_carries_the_last_states_exact_stamp(paused, stamp):
    message = pause_answer(paused, stamp)
    assert message.startswith("paused" if paused else "running")
    assert paused_stamp_ns(message) == stamp


@pytest.mark.parametrize("message", ["", "paused at t = 0.313 s", "(last state stamped x ns)"])
def test_a_message_without_the_stamp_gives_none(message):
    assert paused_stamp_ns(message) is None
