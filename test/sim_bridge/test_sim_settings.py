"""The sim node's ROS-free interface pieces: the ~/set_pause answer, read back by apc_bringup;
the publish rates of its decimated topics; when a realtime step is due."""

import math

import pytest

from msg_tools.errors import ConfigError
from sim_bridge.sim_settings import (
    NodeSettings,
    pause_answer,
    paused_stamp_ns,
    publish_every,
    realtime_step_due_ns,
)

MS = 1_000_000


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


def test_on_schedule_a_realtime_step_is_due_at_its_tick_answered_or_not():
    # State k went out 0.12 ms after its tick at 1 ms; the next tick is 2 ms.
    for answered in (True, False):
        assert realtime_step_due_ns(2 * MS, answered, MS + 120_000, MS // 2) == 2 * MS


def test_a_state_published_late_keeps_its_answer_window_unless_answered():
    # The sim woke 0.9 ms late: state k went out at 1.95 ms, 0.05 ms before the next tick.
    late = MS + 950_000
    assert realtime_step_due_ns(2 * MS, False, late, MS // 2) == late + MS // 2
    assert realtime_step_due_ns(2 * MS, True, late, MS // 2) == 2 * MS  # its answer is in
    # A catch-up step (its tick long past) waits as long, and no longer.
    assert realtime_step_due_ns(MS, False, 5 * MS, MS // 2) == 5 * MS + MS // 2
    # Window 0: the tick, whatever (the behaviour before the window).
    assert realtime_step_due_ns(MS, False, 5 * MS, 0) == MS


@pytest.mark.parametrize("window", [-0.1, 0.95, 1.0, math.nan, math.inf])
def test_an_answer_window_outside_0_to_0_9_steps_is_refused_with_its_value(window):
    with pytest.raises(ConfigError, match=rf"answer_window={window} must be in \[0, 0.9\]"):
        NodeSettings(answer_window=window)
