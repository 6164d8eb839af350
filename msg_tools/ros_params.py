"""Declare ROS 2 parameters with descriptors and ranges from `ParamSpec` s (rclpy).

The nodes of this package declare every parameter through `declare_all`, so that each one has a
description, a type, a range where one exists and a read-only flag, as ``ros2 param describe``
shows them; the specs themselves, `specs_from_dataclass` and ``--help`` live in
`msg_tools.params` (no rclpy), re-exported here. A config dataclass stays the validator: the
node builds it from the parameter values and reports its ``ConfigError`` message.

Whole numbers are accepted for double parameters and double arrays, at start-up and at run time
(rclpy itself is strict: a YAML ``gravity: 10`` or ``ros2 param set /disturbance
push.duration 1`` sends an INTEGER, which it refuses for a DOUBLE parameter):

- at start-up `declare_all` reads each override before declaring (``-p``, ``--params-file``),
  converts it (`msg_tools.params.coerce`), checks its type and range (`check_value`) and
  declares the converted value; a wrong type or a value out of range raises `ParameterError`
  with one line naming the parameter, what was given and what is accepted;
- at run time `accept_whole_numbers` registers a pre-set callback
  (``Node.add_pre_set_parameters_callback``, rclpy >= Jazzy) that converts integer values of
  double parameters before rclpy checks their type.

`startup_failure` turns a start-up exception into the one line on stderr and exit code 2.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence, Sized
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _impl
from rclpy.node import Node
from rclpy.parameter import Parameter

from msg_tools.dds import use_package_profile
from msg_tools.params import (
    ParameterError,
    ParamSpec,
    attribute_docs,
    check_number,
    check_value,
    check_vector,
    coerce,
    flatten_params,
    specs_from_dataclass,
    type_of_value,
)

__all__ = [
    "STARTUP_ERRORS",
    "ParamSpec",
    "ParameterError",
    "accept_whole_numbers",
    "attribute_docs",
    "check_number",
    "check_vector",
    "declare_all",
    "descriptor",
    "init_node_process",
    "flatten_params",
    "specs_from_dataclass",
    "startup_failure",
    "unknown_overrides",
]

#: Parameters rclpy declares or interprets itself; never reported as unknown.
_RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")
_RCLPY_PREFIXES = ("qos_overrides.",)

#: Given types converted to a declared type at run time: whole numbers -> doubles.
_CONVERTIBLE = {
    ParameterType.PARAMETER_DOUBLE: (ParameterType.PARAMETER_INTEGER,),
    ParameterType.PARAMETER_DOUBLE_ARRAY: (
        ParameterType.PARAMETER_INTEGER_ARRAY,
        ParameterType.PARAMETER_INTEGER,  # repeat_scalar specs only (coerce decides)
        ParameterType.PARAMETER_DOUBLE,
    ),
}

#: What a node's constructor may raise on bad parameters (besides the package's ConfigError).
STARTUP_ERRORS: tuple[type[Exception], ...] = (
    InvalidParameterValueException,
    InvalidParameterTypeException,
    ParameterException,
)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ParameterDescriptor announced for ``spec``."""
    desc = ParameterDescriptor(
        name=spec.name,
        type=spec.ros_type(),
        description=spec.description,
        read_only=spec.read_only,
    )
    if spec.choices:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.range is not None:
        low, high = spec.range
        if desc.type in (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_INTEGER_ARRAY):
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
        elif desc.type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY):
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
            ]
    return desc


def declare_all(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return ``{name: value}`` (overrides applied).

    Each override is converted (whole numbers -> doubles) and checked before it is declared.

    Raises:
        ParameterError: an override has the wrong type or is out of range (one line).
    """
    overrides = getattr(node, "_parameter_overrides", {})
    values = {}
    for spec in specs:
        value = spec.ros_default()
        if spec.name in overrides:
            value = coerce(spec, overrides[spec.name].value)
            reason = check_value(spec, value)
            if reason:
                raise ParameterError(reason)
        if value is None or (isinstance(value, list) and not value):
            # No value, or an empty list (rclpy types it as a byte array): declare by type.
            node.declare_parameter(
                spec.name, Parameter.Type(spec.ros_type()), descriptor(spec), ignore_override=True
            )
            values[spec.name] = value
        else:
            param = node.declare_parameter(spec.name, value, descriptor(spec), ignore_override=True)
            values[spec.name] = param.value
    return values


def accept_whole_numbers(node: Node, specs: Sequence[ParamSpec]) -> None:
    """At run time, convert whole numbers given for the double parameters of ``specs``.

    ``ros2 param set /disturbance push.duration 1`` sends an INTEGER; rclpy would refuse it for a
    DOUBLE parameter. A ``repeat_scalar`` double array given one number gets it per element.
    Register once per node (rclpy concatenates what every pre-set callback returns).
    """
    by_name = {spec.name: spec for spec in specs}

    def convert(params: list[Parameter]) -> list[Parameter]:
        out = []
        for param in params:
            spec = by_name.get(param.name)
            if spec is not None and param.type_.value in _CONVERTIBLE.get(spec.ros_type(), ()):
                current = node.get_parameter(param.name).value
                length = len(current) if isinstance(current, Sized) else None
                value = coerce(spec, param.value, length)
                if type_of_value(value) == spec.ros_type():
                    param = Parameter(param.name, Parameter.Type(spec.ros_type()), value)
            out.append(param)
        return out

    node.add_pre_set_parameters_callback(convert)


def unknown_overrides(node: Node) -> list[str]:
    """Names given on the command line or in a params file that the node never declared."""
    overrides = getattr(node, "_parameter_overrides", {})
    return sorted(
        name
        for name in overrides
        if not node.has_parameter(name)
        and name not in _RCLPY_PARAMETERS
        and not name.startswith(_RCLPY_PREFIXES)
    )


def unknown_message(unknown: Sequence[str], valid: Sequence[str]) -> str:
    """``unknown parameter(s) a, b; valid: x, y, ...`` (the one line of every node)."""
    return f"unknown parameter(s) {', '.join(unknown)}; valid: {', '.join(valid)}"


def init_node_process(prog: str, args: list[str] | None) -> int:
    """``rclpy.init(args=args)``; 0, or 2 after one line on stderr if rcl refuses the command line
    (a malformed ``-p`` rule, an unknown ROS argument). The package's Fast DDS profile applies
    (`msg_tools.dds`)."""
    use_package_profile()
    try:
        rclpy.init(args=args)
    except (_impl.RCLError, _impl.UnknownROSArgsError) as exc:
        text = " ".join(str(exc).split(", at /")[0].split())
        if isinstance(exc, _impl.UnknownROSArgsError):
            text = f"unknown ROS argument(s) {text}"
        print(f"{prog}: invalid command line: {text}", file=sys.stderr, flush=True)
        return 2
    return 0


def startup_failure(prog: str, exc: BaseException) -> int:
    """Write ``exc`` as one line on stderr (``prog: invalid parameters: ...``) and return 2."""
    text = " ".join(str(exc).split())
    print(f"{prog}: invalid parameters: {text}", file=sys.stderr, flush=True)
    return 2
