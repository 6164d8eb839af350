"""The controller's ROS parameter table (apc_controller.controller_params): names, round trip,
the YAML file, messages that name the parameter."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import (
    PARAMETERS,
    config_from_params,
    config_to_params,
    flatten_params,
    parameter_name,
)
from msg_tools.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def test_params_round_trip_and_unknown_names() -> None:
    config = ControllerConfig(mode="id", support_margin=0.005, trajectory="hold")
    params = config_to_params(config)
    assert set(params) == {spec.name for spec in PARAMETERS}
    assert config_from_params(params) == config
    with pytest.raises(ConfigError, match=r"unknown controller parameter\(s\) gain; valid: joints"):
        config_from_params({"gain": 1.0})
    nested = {"apc": {"method": "orthogonal"}, "trajectory": {"period": 4.0}}
    assert flatten_params(nested) == {"apc.method": "orthogonal", "trajectory.period": 4.0}
    assert config_from_params(nested).squat_period == 4.0


def test_the_yaml_file_holds_the_defaults() -> None:
    doc = yaml.safe_load((REPO / "config" / "controller.yaml").read_text())
    params = doc["apc_controller"]["ros__parameters"]
    # every parameter but hold_pose (an empty list has no type in a ROS 2 params file)
    assert set(flatten_params(params)) == {s.name for s in PARAMETERS} - {"trajectory.hold_pose"}
    assert config_from_params(params) == ControllerConfig()


def test_validation_messages_name_the_parameter_not_the_field() -> None:
    with pytest.raises(ConfigError, match=r"^apc\.method='newton' must be one of"):
        config_from_params({"apc.method": "newton"})
    with pytest.raises(ConfigError, match=r"^trajectory\.period=-1\.0 must be > 0"):
        config_from_params({"trajectory": {"period": -1.0}})
    with pytest.raises(ConfigError, match=r"^kp has 2 values"):
        config_from_params({"kp": [1.0, 2.0]})
    assert parameter_name("apc_method") == "apc.method"
    assert parameter_name("kp") == "kp"


def test_every_field_has_one_parameter_with_its_default() -> None:
    defaults = config_to_params(ControllerConfig())
    assert [s.name for s in PARAMETERS] == list(defaults)
    for spec in PARAMETERS:
        assert spec.ros_default() == defaults[spec.name], spec.name
