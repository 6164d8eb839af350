"""msg_tools.params: conversion of whole numbers, type and range checks, --help detection."""

from __future__ import annotations

import math

from msg_tools.params import (
    DOUBLE,
    DOUBLE_ARRAY,
    STRING_ARRAY,
    ParamSpec,
    check_value,
    coerce,
    format_help,
    help_requested,
)

DURATION = ParamSpec("push.duration", 0.125, "[s] duration", range=(1e-6, 3600.0))
GAINS = ParamSpec("kp", (50.0, 50.0), "[1/s²] gains", range=(0.0, math.inf), repeat_scalar=True)
FORCE = ParamSpec("push.force", (2.0, 0.0, 0.0), "[N] force")


def test_whole_numbers_become_doubles_and_nothing_else_is_converted() -> None:
    assert coerce(DURATION, 1) == 1.0 and isinstance(coerce(DURATION, 1), float)
    assert coerce(FORCE, [2, 0, 1]) == [2.0, 0.0, 1.0]
    assert all(isinstance(x, float) for x in coerce(FORCE, (2, 0, 1)))
    assert coerce(GAINS, 40) == [40.0, 40.0]  # one number per element, default's length
    assert coerce(GAINS, 40, length=3) == [40.0, 40.0, 40.0]
    assert coerce(FORCE, 2) == 2  # not a repeat_scalar spec: left for the type check
    assert coerce(DURATION, True) is True  # a bool is not a number here
    assert coerce(DURATION, "1") == "1"


def test_check_value_names_parameter_given_and_accepted() -> None:
    assert check_value(DURATION, 1.0) == ""
    assert check_value(DURATION, "foo") == (
        "push.duration='foo' is a string; accepted: a number in [1e-06, 3600]"
    )
    assert check_value(DURATION, -1.0) == (
        "push.duration=-1.0 is out of range; push.duration accepts a number in [1e-06, 3600]"
    )
    assert check_value(DURATION, math.nan).startswith("push.duration=nan is out of range")
    assert check_value(GAINS, [1.0, -2.0]).startswith("kp[1]=-2.0 is out of range")
    assert check_value(FORCE, 2).startswith("push.force=2 is an integer; accepted: a list")
    names = ParamSpec("schedule.names", (), "names", type_=STRING_ARRAY)
    assert check_value(names, []) == ""  # an empty list fits any array type
    assert names.ros_type() == STRING_ARRAY and DURATION.ros_type() == DOUBLE
    assert GAINS.ros_type() == DOUBLE_ARRAY


def test_help_is_recognised_before_and_after_ros_args_but_not_as_a_value() -> None:
    assert help_requested(["--help"]) and help_requested(["-h"])
    assert help_requested(["--ros-args", "--help"])
    assert not help_requested(["--ros-args", "-p", "mode:=apc"])
    assert not help_requested(["--ros-args", "-r", "-h"])  # the value of -r, not a flag


def test_format_help_lists_every_spec_with_type_default_and_range() -> None:
    text = format_help("prog", "What it does.", [DURATION, GAINS, FORCE])
    assert text.startswith("usage: prog [-h]")
    duration = "  push.duration (double) default: 0.125 range: [1e-06, 3600]\n      [s] duration"
    assert duration in text
    assert "  kp (double array) default: [50.0, 50.0] range: [0, inf]" in text
    assert "  push.force (double array) default: [2.0, 0.0, 0.0]\n" in text
