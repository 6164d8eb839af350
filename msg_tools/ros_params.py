"""Declare ROS 2 parameters with descriptors and ranges, from specs or from a config dataclass.

The nodes of this package declare every parameter through `declare_all`, so that each one has a
description, a type, a range where one exists and a read-only flag, as ``ros2 param describe``
shows them. `specs_from_dataclass` turns the fields of a frozen config dataclass (such as
``SimConfig``) into specs whose descriptions come from the class docstring's ``Attributes:``
section, so the parameter descriptions cannot drift from the code. The dataclass itself stays the
validator: the node builds it from the parameter values and reports its ``ConfigError`` message.

rclpy types are strict: a YAML ``gravity: 10`` for a double parameter is refused with rclpy's own
reason ("of type 'INTEGER', expecting type 'DOUBLE'"); write ``10.0``.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

#: Parameters rclpy declares or interprets itself; never reported as unknown.
_RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")
_RCLPY_PREFIXES = ("qos_overrides.",)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter to declare.

    Attributes:
        name: parameter name (dots for namespaces, e.g. ``push.force``).
        default: default value; its Python type sets the ROS type (tuples of floats become
            double arrays, tuples of str string arrays; give ``type_`` for an empty default).
        description: one line, with the unit in brackets.
        range: inclusive ``(low, high)`` for numbers; None for no range.
        read_only: refuse changes after start-up.
        choices: allowed strings, written in the descriptor's ``additional_constraints``
            (the node's validation callback enforces them).
        type_: explicit ParameterType (needed when ``default`` is an empty sequence).
    """

    name: str
    default: Any
    description: str = ""
    range: tuple[float, float] | None = None
    read_only: bool = False
    choices: tuple[str, ...] | None = None
    type_: int | None = None

    def ros_type(self) -> int:
        """The rcl_interfaces ParameterType of this spec."""
        if self.type_ is not None:
            return self.type_
        return _ros_type_of(self.default, self.name)

    def descriptor(self) -> ParameterDescriptor:
        """The ParameterDescriptor announced for this parameter."""
        desc = ParameterDescriptor(
            name=self.name,
            type=self.ros_type(),
            description=self.description,
            read_only=self.read_only,
        )
        if self.choices:
            desc.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.range is not None:
            low, high = self.range
            if desc.type in (
                ParameterType.PARAMETER_INTEGER,
                ParameterType.PARAMETER_INTEGER_ARRAY,
            ):
                desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
            elif desc.type in (
                ParameterType.PARAMETER_DOUBLE,
                ParameterType.PARAMETER_DOUBLE_ARRAY,
            ):
                desc.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)
                ]
        return desc

    def ros_default(self) -> Any:
        """The default as rclpy wants it (lists, floats for double arrays)."""
        value = self.default
        if isinstance(value, tuple):
            value = list(value)
        if self.ros_type() == ParameterType.PARAMETER_DOUBLE_ARRAY:
            value = [float(x) for x in value]
        if self.ros_type() == ParameterType.PARAMETER_DOUBLE and isinstance(value, int):
            value = float(value)
        return value


def _ros_type_of(value: Any, name: str) -> int:
    if isinstance(value, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(value, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(value, str):
        return ParameterType.PARAMETER_STRING
    if isinstance(value, (list, tuple)):
        if not value:
            raise TypeError(f"parameter '{name}': an empty default needs an explicit type_")
        if all(isinstance(v, str) for v in value):
            return ParameterType.PARAMETER_STRING_ARRAY
        if all(isinstance(v, bool) for v in value):
            return ParameterType.PARAMETER_BOOL_ARRAY
        if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return ParameterType.PARAMETER_INTEGER_ARRAY
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return ParameterType.PARAMETER_DOUBLE_ARRAY
    raise TypeError(f"parameter '{name}': no ROS type for default {value!r}")


def attribute_docs(cls: type) -> dict[str, str]:
    """``{attribute: one-line description}`` from a Google-style ``Attributes:`` section."""
    doc = inspect.getdoc(cls) or ""
    match = re.search(r"^Attributes:\n((?:[ \t]+.*\n?|\n)*)", doc, flags=re.MULTILINE)
    if not match:
        return {}
    out: dict[str, str] = {}
    current = None
    for line in match.group(1).splitlines():
        item = re.match(r"^\s{4}(\w+)(?: \([^)]*\))?:\s*(.*)$", line)
        if item:
            current = item.group(1)
            out[current] = item.group(2).strip()
        elif current and line.strip():
            out[current] += " " + line.strip()
        elif not line.strip():
            current = None
    return out


def specs_from_dataclass(
    instance: Any,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    read_only: Iterable[str] = (),
    prefix: str = "",
) -> list[ParamSpec]:
    """One ParamSpec per field of the dataclass ``instance``, its values as defaults.

    Args:
        instance: a dataclass instance (the defaults), e.g. ``SimConfig()``.
        ranges: inclusive ``(low, high)`` per field name, announced in the descriptors.
        read_only: fields that may not change after start-up.
        prefix: prepended to every name (e.g. ``"sim."``).
    """
    ranges = ranges or {}
    read_only = set(read_only)
    docs = attribute_docs(type(instance))
    specs = []
    for f in dataclasses.fields(instance):
        specs.append(
            ParamSpec(
                name=prefix + f.name,
                default=getattr(instance, f.name),
                description=docs.get(f.name, ""),
                range=ranges.get(f.name),
                read_only=f.name in read_only,
            )
        )
    return specs


def declare_all(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return ``{name: value}`` (overrides applied).

    Raises:
        rclpy.exceptions.InvalidParameterValueException: an override is outside its range.
        rclpy.exceptions.InvalidParameterTypeException: an override has the wrong type.
    """
    values = {}
    for spec in specs:
        ros_type = spec.ros_type()
        default = spec.ros_default()
        if isinstance(default, list) and not default:
            # rclpy types an empty list as a byte array: declare by type, then read back.
            param = node.declare_parameter(spec.name, Parameter.Type(ros_type), spec.descriptor())
            values[spec.name] = [] if param.value is None else param.value
        else:
            param = node.declare_parameter(spec.name, default, spec.descriptor())
            values[spec.name] = param.value
    return values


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


def check_number(name: str, value: Any, low: float, high: float, low_open: bool = False) -> str:
    """'' if ``value`` is a finite number in range, else the reason (for SetParametersResult)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{name}={value!r} must be a number"
    low_ok = value > low if low_open else value >= low
    if not (math.isfinite(value) and low_ok and value <= high):
        bound = f"> {low}" if low_open else f">= {low}"
        return f"{name}={value} must be {bound} and <= {high}"
    return ""


def check_vector(name: str, value: Any, length: int = 3) -> str:
    """'' if ``value`` is ``length`` finite numbers, else the reason."""
    try:
        items = [float(x) for x in value]
    except (TypeError, ValueError):
        return f"{name}={value!r} must be {length} numbers"
    if len(items) != length:
        return f"{name}={items} must have {length} components, got {len(items)}"
    bad = [i for i, x in enumerate(items) if not math.isfinite(x)]
    if bad:
        return f"{name}[{bad[0]}]={items[bad[0]]} must be finite"
    return ""
