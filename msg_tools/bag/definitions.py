"""What a bag holds besides the messages: each type's ``ros2msg`` schema (the message definition
and its type hash, as rosbag2 stores them), the QoS descriptions of ``metadata.yaml``, the format
constants, and `BagError`."""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from msg_tools.errors import ApcError

MCAP_MAGIC = b"\x89MCAP0\r\n"
SEPARATOR = "=" * 80
ROSBAG2_VERSION = 9
# rosbag2 writes an infinite duration (deadline, lifespan, lease) as this pair.
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}

_BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
}  # fmt: skip


class BagError(ApcError):
    """A bag cannot be written or read; the message says which file and why."""


# --------------------------------------------------------------------------- message definitions


def _share_dirs() -> list[Path]:
    """Share directories to look for ``<pkg>/msg/<Type>.msg`` (ament prefixes, then this venv)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


def _split_type(msgtype: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, Type)."""
    parts = msgtype.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"'{msgtype}' is not a message type name (pkg/msg/Type)")


def _find_share_file(pkg: str, name: str, suffix: str) -> Path | None:
    for share in _share_dirs():
        path = share / pkg / "msg" / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def _msg_dependencies(text: str, pkg: str) -> list[str]:
    """The non-builtin field types of a .msg text, as ``pkg/Type``, in order of appearance."""
    deps: list[str] = []
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        type_token = line.split()[0]  # constants ("uint8 OK=0") have builtin types only
        base = re.sub(r"\[.*\]$", "", type_token)
        base = re.sub(r"<=\d+$", "", base)
        if base in _BUILTIN_TYPES:
            continue
        if base == "Header":
            dep = "std_msgs/Header"
        elif "/" in base:
            dep_pkg, dep_name = _split_type(base)
            dep = f"{dep_pkg}/{dep_name}"
        else:
            dep = f"{pkg}/{base}"
        if dep not in deps:
            deps.append(dep)
    return deps


def message_definition(msgtype: str) -> str:
    """The ``ros2msg`` schema text rosbag2 stores for ``msgtype`` (``pkg/msg/Type``).

    Built from the installed ``.msg`` files (comments kept, as rosbag2 does): the root text, then
    for each dependency, depth first and once each, a line of 80 ``=``, ``MSG: pkg/Type`` and the
    dependency's text. Types whose files are not installed come from the rosbags Jazzy typestore.

    Raises:
        BagError: the type is known neither to the share directories nor to rosbags.
    """
    pkg, name = _split_type(msgtype)
    root = _find_share_file(pkg, name, ".msg")
    if root is None:
        return _typestore_definition(msgtype)
    root_text = root.read_text()
    parts = [root_text.rstrip("\n")]
    done = {f"{pkg}/{name}"}
    stack = list(reversed(_msg_dependencies(root_text, pkg)))
    while stack:
        dep = stack.pop()
        if dep in done:
            continue
        done.add(dep)
        dep_pkg, dep_name = _split_type(dep)
        path = _find_share_file(dep_pkg, dep_name, ".msg")
        if path is None:
            return _typestore_definition(msgtype)
        text = path.read_text()
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        stack.extend(reversed([d for d in _msg_dependencies(text, dep_pkg) if d not in done]))
    return "\n".join(parts) + "\n"


def _typestore_definition(msgtype: str) -> str:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        text, _ = store.generate_msgdef(_normalize(msgtype), ros_version=2)
    except Exception as exc:  # rosbags raises its own errors for unknown types
        raise BagError(f"no message definition for '{msgtype}': {exc}") from exc
    return text


def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash (``RIHS01_<hex>``): from the installed ``.json``, else rosbags."""
    pkg, name = _split_type(msgtype)
    path = _find_share_file(pkg, name, ".json")
    full = f"{pkg}/msg/{name}"
    if path is not None:
        try:
            hashes = json.loads(path.read_text()).get("type_hashes", [])
            for entry in hashes:
                if entry.get("type_name") == full:
                    return str(entry["hash_string"])
        except (ValueError, KeyError):
            pass
    try:
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(full)
    except Exception:  # unknown to rosbags too: rosbag2 leaves the hash empty then
        return ""


def _normalize(msgtype: str) -> str:
    pkg, name = _split_type(msgtype)
    return f"{pkg}/msg/{name}"


# --------------------------------------------------------------------------- QoS descriptions


def qos_profile_dict(
    *,
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
    deadline: Mapping[str, int] = INFINITE_DURATION,
    lifespan: Mapping[str, int] = INFINITE_DURATION,
    liveliness: str = "automatic",
    liveliness_lease_duration: Mapping[str, int] = INFINITE_DURATION,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 (metadata version 9) writes it."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(deadline),
        "lifespan": dict(lifespan),
        "liveliness": liveliness,
        "liveliness_lease_duration": dict(liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def _yaml_dump(data: object) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


