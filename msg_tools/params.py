"""The one parameter scheme of the nodes: ParamSpec, checks, ``--help`` (no rclpy here).

Every node of this package describes its ROS parameters as `ParamSpec` s (name, default, type,
description with the unit in brackets, range, read-only flag, choices) and declares them through
`msg_tools.ros_params.declare_all`. This module holds what does not need rclpy, so that the
ROS-free core (the controller's parameter table, `apc_controller.scenario`) and ``--help`` use
the same specs without importing rclpy:

- `ParamSpec`, `specs_from_dataclass` (descriptions from a config dataclass's ``Attributes:``);
- `flatten_params`: nested YAML groups -> dotted names;
- `coerce` / `check_value`: a value given for a spec -> the value declared, or one line naming
  the parameter, what was given and what is accepted. Whole numbers are accepted for double
  parameters and double arrays (``-p push.duration:=1``, YAML ``gravity: 10``) and converted;
- `help_requested` / `format_help`: ``--help`` of a node, from its specs, without starting rclpy.

Type codes are rcl_interfaces' ``ParameterType`` values (the same integers, defined here).
"""

from __future__ import annotations

import array
import dataclasses
import inspect
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from msg_tools.errors import ConfigError

# rcl_interfaces/msg/ParameterType values.
NOT_SET = 0
BOOL = 1
INTEGER = 2
DOUBLE = 3
STRING = 4
BYTE_ARRAY = 5
BOOL_ARRAY = 6
INTEGER_ARRAY = 7
DOUBLE_ARRAY = 8
STRING_ARRAY = 9

#: Type names as ``--help`` and the error messages write them.
TYPE_NAMES = {
    BOOL: "bool",
    INTEGER: "integer",
    DOUBLE: "double",
    STRING: "string",
    BYTE_ARRAY: "byte array",
    BOOL_ARRAY: "bool array",
    INTEGER_ARRAY: "integer array",
    DOUBLE_ARRAY: "double array",
    STRING_ARRAY: "string array",
}

#: Command-line words that ask for the usage.
HELP_FLAGS = ("-h", "--help")


class ParameterError(ConfigError):
    """A parameter value of the wrong type or out of range; the message is one line."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter to declare.

    Attributes:
        name: parameter name (dots for namespaces, e.g. ``push.force``).
        default: default value; its Python type sets the ROS type (tuples of floats become
            double arrays, tuples of str string arrays; give ``type_`` for an empty default).
            None: no default (declared by type, the value None unless given).
        description: one line, with the unit in brackets.
        range: inclusive ``(low, high)`` for numbers (each element of a number array); None
            for no range.
        read_only: refuse changes after start-up.
        choices: allowed strings, written in the descriptor's ``additional_constraints``
            (the node's validation enforces them).
        type_: explicit ParameterType (needed when ``default`` is None or an empty sequence).
        field: the config dataclass field this parameter sets ('' if none or the same name).
        repeat_scalar: a single number given for this double array is repeated to the length
            of the current value (the default at start-up): ``kp:=50`` for every joint.
    """

    name: str
    default: Any
    description: str = ""
    range: tuple[float, float] | None = None
    read_only: bool = False
    choices: tuple[str, ...] | None = None
    type_: int | None = None
    field: str = ""
    repeat_scalar: bool = False

    def ros_type(self) -> int:
        """The rcl_interfaces ParameterType of this spec."""
        if self.type_ is not None:
            return self.type_
        return _ros_type_of(self.default, self.name)

    def type_name(self) -> str:
        """``double``, ``string array``, ... (for ``--help`` and messages)."""
        return TYPE_NAMES.get(self.ros_type(), "?")

    def ros_default(self) -> Any:
        """The default as rclpy wants it (lists, floats for doubles); None for no default."""
        value = self.default
        if value is None:
            return None
        if isinstance(value, tuple):
            value = list(value)
        if self.ros_type() == DOUBLE_ARRAY:
            value = [float(x) for x in value]
        if self.ros_type() == DOUBLE and isinstance(value, int):
            value = float(value)
        return value

    def accepted(self) -> str:
        """What this parameter accepts, in words (the end of an error message)."""
        kind = self.ros_type()
        text = {
            DOUBLE: "a number",
            DOUBLE_ARRAY: "a list of numbers",
            INTEGER: "a whole number",
            INTEGER_ARRAY: "a list of whole numbers",
            BOOL: "true or false",
            BOOL_ARRAY: "a list of true/false",
            STRING: "a string",
            STRING_ARRAY: "a list of strings",
        }.get(kind, self.type_name())
        if self.range is not None:
            text += f" in [{_num(self.range[0])}, {_num(self.range[1])}]"
        if self.choices:
            text += " (one of " + ", ".join(self.choices) + ")"
        return text


def _num(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def _ros_type_of(value: Any, name: str) -> int:
    if isinstance(value, bool):
        return BOOL
    if isinstance(value, int):
        return INTEGER
    if isinstance(value, float):
        return DOUBLE
    if isinstance(value, str):
        return STRING
    if isinstance(value, (list, tuple)):
        if not value:
            raise TypeError(f"parameter '{name}': an empty default needs an explicit type_")
        if all(isinstance(v, str) for v in value):
            return STRING_ARRAY
        if all(isinstance(v, bool) for v in value):
            return BOOL_ARRAY
        if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return INTEGER_ARRAY
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return DOUBLE_ARRAY
    raise TypeError(f"parameter '{name}': no ROS type for default {value!r}")


def type_of_value(value: Any) -> int:
    """The ParameterType a given value has (NOT_SET for None; '?' types give NOT_SET)."""
    if value is None:
        return NOT_SET
    if isinstance(value, (list, tuple)) and not value:
        return NOT_SET  # an empty list fits any array type
    try:
        return _ros_type_of(value, "")
    except TypeError:
        return NOT_SET


def coerce(spec: ParamSpec, value: Any, length: int | None = None) -> Any:
    """``value`` as declared for ``spec``: whole numbers -> doubles for double (array) specs.

    Args:
        spec: the parameter.
        value: what was given (an override or a SetParameters value).
        length: for a ``repeat_scalar`` spec, how many copies a single number becomes
            (default: the length of the spec's default).

    Returns:
        The converted value, or ``value`` unchanged when no conversion applies (the type
        check then decides).
    """
    kind = spec.ros_type()
    if isinstance(value, (tuple, array.array)):  # rclpy gives number arrays as array.array
        value = list(value)
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == DOUBLE and is_number:
        return float(value)
    if kind == DOUBLE_ARRAY:
        if is_number and spec.repeat_scalar:
            n = length if length is not None else len(spec.default or ())
            return [float(value)] * n
        if isinstance(value, (list, tuple)) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value
        ):
            return [float(x) for x in value]
    return value


def check_value(spec: ParamSpec, value: Any) -> str:
    """'' if ``value`` (after `coerce`) has the spec's type and is in its range, else one line.

    The line names the parameter, what was given and what is accepted, e.g.
    ``support_margin='foo' is a string; accepted: a number in [0, inf]``.
    """
    if value is None:
        return ""
    kind = spec.ros_type()
    given = type_of_value(value)
    if given != kind and not (given == NOT_SET and kind in _ARRAYS and isinstance(value, list)):
        what = TYPE_NAMES.get(given, type(value).__name__)
        return f"{spec.name}={_show(value)} is {_article(what)}; accepted: {spec.accepted()}"
    if spec.range is not None and kind in (DOUBLE, INTEGER, DOUBLE_ARRAY, INTEGER_ARRAY):
        low, high = spec.range
        items = value if isinstance(value, list) else [value]
        for i, x in enumerate(items):
            if not (low <= x <= high):  # NaN fails too
                where = f"{spec.name}[{i}]" if isinstance(value, list) else spec.name
                return (
                    f"{where}={_show(x)} is out of range; {spec.name} accepts {spec.accepted()}"
                )
    return ""


_ARRAYS = (BOOL_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY, STRING_ARRAY, BYTE_ARRAY)


def _article(what: str) -> str:
    return ("an " if what[:1] in "aeiou" else "a ") + what


def _show(value: Any) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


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


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML groups -> flat dotted ROS names: ``{'apc': {'method': x}}`` -> ``apc.method``."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, name + "."))
        else:
            flat[name] = value
    return flat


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


# -- --help ------------------------------------------------------------------------------------


def help_requested(argv: Sequence[str]) -> bool:
    """True if ``-h`` or ``--help`` is among the words (before or after ``--ros-args``).

    A word that is the value of a ``-p``/``-r``/``--params-file`` option is not a flag.
    """
    words = list(argv)
    for i, word in enumerate(words):
        if word in HELP_FLAGS and not (i > 0 and words[i - 1] in _VALUE_OPTIONS):
            return True
    return False


_VALUE_OPTIONS = ("-p", "--param", "-r", "--remap", "--params-file", "-e", "--enclave",
                  "--log-level", "--log-config-file")


def format_help(
    prog: str, summary: str, specs: Sequence[ParamSpec], notes: str = ""
) -> str:
    """The ``--help`` text of a node: usage, then one block per parameter.

    Each parameter shows name, type, default, range or choices, read-only, and its description.
    """
    lines = [
        f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] ...]",
        "",
        summary.replace("``", "").strip(),
        "",
        "options:",
        "  -h, --help    show this help and exit (no node is started)",
        "",
        "parameters (NAME (TYPE) default: VALUE [range] [read-only]: description):",
    ]
    for spec in specs:
        default = "(none)" if spec.default is None else _show(spec.ros_default())
        extra = ""
        if spec.range is not None:
            extra += f" range: [{_num(spec.range[0])}, {_num(spec.range[1])}]"
        if spec.choices:
            extra += " choices: " + "|".join(spec.choices)
        if spec.read_only:
            extra += " read-only"
        lines.append(f"  {spec.name} ({spec.type_name()}) default: {default}{extra}")
        if spec.description:
            lines.append(f"      {spec.description}")
    if notes:
        lines += ["", notes.strip()]
    lines += [
        "",
        "Whole numbers are accepted for double parameters. A parameter of the wrong type, out of "
        "range or unknown: one line on stderr, exit code 2.",
    ]
    return "\n".join(lines) + "\n"
