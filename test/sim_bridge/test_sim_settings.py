"""The sim node's ROS-free interface pieces: the ~/set_pause answer, read back by apc_bringup;
the publish rates of its decimated topics."""

import math

import pytest

from msg_tools.errors import ConfigError
from sim_bridge.sim_settings import NodeSettings, pause_answer, paused_stamp_ns, publish_every


@pytest.mark.parametrize(("paused", "stamp"), [(True, 0), (True, 313_000_000), (False, 10**13)])
def test_the_pause_answer_carries_the_last_states_exact_stamp(paused, stamp):
    message = pause_answer(paused, stamp)
    assert message.startswith("paused" if paused else "running")
    assert paused_stamp_ns(message) == stamp


@pytest.mark.parametrize("message", ["", "paused at t = 0.313 s", "(last state stamped x ns)"])
def test_a_message_without_the_stamp_gives_none(message):
    assert paused_stamp_ns(message) is None


@pytest.mark.parametrize(("rate", "every"), [(100.0, 10), (1000.0, 1), (5000.0, 1), (300.0, 3)])
def test_a_topic_at_a_rate_goes_out_every_whole_number_of_steps(rate, every):
    assert publish_every(rate, 0.001) == every


@pytest.mark.parametrize("name", ["clock_rate", "foot_pose_rate"])
@pytest.mark.parametrize("rate", [0.0, -1.0, math.inf, math.nan])
def test_a_publish_rate_must_be_positive_and_the_error_names_it(name, rate):
    with pytest.raises(ConfigError, match=f"{name}={rate} Hz must be > 0"):
        NodeSettings(**{name: rate})
