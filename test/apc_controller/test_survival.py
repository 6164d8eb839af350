"""survives(): verdicts on hand-made logs, one check at a time."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from apc_controller.survival import SurvivalConfig, survives
from msg_tools.errors import ConfigError
from sim_bridge.push import Push

DT = 0.001
PUSH = Push("trunk", (5.0, 0.0, 0.0), start=0.5, duration=0.125)  # ends at 0.625 s
CHECK = 0.625 + 2.0


def make_log(duration: float = 3.0, n: int = 5, error: float = 1e-3) -> SimpleNamespace:
    """A calm run: flat foot, nothing touching, every joint ``error`` off its reference."""
    steps = int(round(duration / DT))
    q_ref = np.tile(np.linspace(-0.4, 0.2, n), (steps, 1))
    return SimpleNamespace(
        dt=DT,
        t=np.arange(steps) * DT,
        q=q_ref + error,
        q_ref=q_ref,
        foot_tilt=np.full(steps, math.radians(0.03)),
        fallen=np.zeros(steps, dtype=bool),
    )


def test_calm_log_survives_with_its_numbers():
    v = survives(make_log(), PUSH)
    assert v.survived and v.reason == "survived"
    assert v.max_tilt_deg == pytest.approx(0.03)
    assert v.recovery_error == pytest.approx(1e-3)
    assert not v.touched and v.failure_time is None
    assert v.check_time == pytest.approx(CHECK)
    assert v.within_tilt_target(2.0)
    assert v.to_dict()["max_tilt_deg"] == pytest.approx(0.03)


def test_tilt_over_the_threshold_fails_at_that_time():
    log = make_log()
    log.foot_tilt[700] = math.radians(5.2)
    v = survives(log, PUSH)
    assert not v.survived and v.reason == "tilt"
    assert v.failure_time == pytest.approx(0.7)
    assert v.max_tilt_deg == pytest.approx(5.2)
    assert v.to_dict()["recovery_error"] is None  # JSON-safe


def test_tilt_at_the_threshold_is_not_above_it():
    log = make_log()
    log.foot_tilt[700] = math.radians(5.0)
    v = survives(log, PUSH)
    assert v.survived
    assert not v.within_tilt_target(2.0)


def test_another_link_touching_fails():
    log = make_log()
    log.fallen[900:950] = True  # the sim's flag while the foot is nearly flat: a touch
    log.foot_tilt[900:950] = math.radians(1.0)
    v = survives(log, PUSH)
    assert not v.survived and v.reason == "touched" and v.touched
    assert v.failure_time == pytest.approx(0.9)


def test_fallen_by_tilt_is_a_tilt_failure_not_a_touch():
    log = make_log()
    log.foot_tilt[800:] = math.radians(20.0)  # above the sim's 15°: its flag means the tilt
    log.fallen[800:] = True
    v = survives(log, PUSH)
    assert v.reason == "tilt" and not v.touched


def test_tilt_first_then_touch_reports_the_tilt():
    log = make_log()
    log.foot_tilt[800:] = math.radians(8.0)
    log.fallen[900:] = True
    v = survives(log, PUSH)
    assert v.reason == "tilt" and v.touched
    assert v.failure_time == pytest.approx(0.8)


def test_no_recovery_fails():
    log = make_log()
    log.q[2600:, 2] += 0.06  # knee still 0.061 rad off at the check time
    v = survives(log, PUSH)
    assert not v.survived and v.reason == "not_recovered"
    assert v.recovery_error == pytest.approx(0.061)


def test_large_error_before_the_check_time_is_allowed():
    log = make_log()
    log.q[600:2600, 1] += 0.3  # recovered 25 ms before the check
    assert survives(log, PUSH).survived


def test_error_after_the_check_time_counts_too():
    log = make_log(duration=3.5)
    log.q[3200, 0] += 0.1
    assert survives(log, PUSH).reason == "not_recovered"


def test_log_ending_before_the_check_is_incomplete():
    v = survives(make_log(duration=2.5), PUSH)
    assert not v.survived and v.reason == "incomplete"


def test_nonfinite_state_fails():
    log = make_log()
    log.q[-1, 3] = np.nan
    assert survives(log, PUSH).reason == "not_recovered"
    log = make_log()
    log.foot_tilt[100] = np.nan
    assert survives(log, PUSH).reason == "tilt"


def test_thresholds_come_from_the_config():
    log = make_log()
    log.foot_tilt[700] = math.radians(5.2)
    log.q[-1, 0] += 0.06
    config = SurvivalConfig(max_tilt_deg=6.0, recovery_time=2.0, max_joint_error=0.1)
    assert survives(log, PUSH, config).survived


def test_clearly_failed_is_the_same_tilt_and_touch_rule():
    config = SurvivalConfig()
    assert config.clearly_failed(math.radians(5.1), False)
    assert config.clearly_failed(0.0, True)
    assert not config.clearly_failed(math.radians(4.9), False)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_tilt_deg": 0.0},
        {"max_joint_error": -1.0},
        {"recovery_time": -0.1},
        {"max_tilt_deg": 20.0, "sim_fall_tilt_deg": 15.0},
        {"max_tilt_deg": math.nan},
    ],
)
def test_bad_thresholds_are_refused(kwargs):
    with pytest.raises(ConfigError):
        SurvivalConfig(**kwargs)
