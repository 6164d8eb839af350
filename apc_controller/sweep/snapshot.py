"""A deep copy that keeps numpy views views: how a trial gets the controller of the push instant.

``copy.deepcopy`` copies every numpy view as a detached array, so an object holding a buffer and
a view of it (the disturbance estimate and its read-only view, the ZMP map's rows, the polygon's
edge normals) comes out holding two unrelated arrays, and stops doing what the original did.
:func:`copy_keeping_views` copies each buffer once and rebuilds every view on the copy (same
offset, shape and strides, same writeable flag). Objects passed as ``shared`` are not copied,
and views of their buffers stay views of them.

The sweep shares the controller's :class:`~apc_controller.model.LegModel`: it is scratch space
that :meth:`~apc_controller.controller.ApcController.step` recomputes (``model.update``) before
it reads it, so the copy and the original may use one model as long as they do not step at the
same time (a worker runs one trial at a time per thread). Whether the copy is faithful is
tested as it matters: a trial equals the whole run from t = 0 bit for bit, for every variant.
"""

from __future__ import annotations

import copy
import types
from collections.abc import Iterable
from typing import Any, TypeVar

import numpy as np

__all__ = ["copy_keeping_views"]

T = TypeVar("T")

_ATOMS = (
    type(None), bool, int, float, complex, str, bytes, type, types.ModuleType,
    types.FunctionType, types.BuiltinFunctionType, types.MethodType,
)  # fmt: skip


def _walk(root: object, skip: set[int]) -> list[np.ndarray]:
    """Every ndarray reachable from ``root`` through attributes and containers (not through the
    objects whose ids are in ``skip``), with the buffers (bases) they are views of."""
    found: list[np.ndarray] = []
    seen: set[int] = set(skip)
    stack: list[Any] = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, _ATOMS):
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            found.append(obj)
            if isinstance(obj.base, np.ndarray):
                stack.append(obj.base)
            if obj.dtype == object:
                stack.extend(obj.flat)
        elif isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset)):
            stack.extend(obj)
        else:
            stack.extend(getattr(obj, "__dict__", {}).values())
            for name in getattr(type(obj), "__slots__", ()):
                if hasattr(obj, name):
                    stack.append(getattr(obj, name))
    return found


def _owner(array: np.ndarray) -> np.ndarray | None:
    """The ndarray that owns ``array``'s memory (itself if it owns it); None if the memory
    belongs to something that is not an ndarray (a foreign buffer)."""
    while isinstance(array.base, np.ndarray):
        array = array.base
    return array if array.base is None else None


def copy_keeping_views(obj: T, shared: Iterable[object] = ()) -> T:
    """A deep copy of ``obj`` in which every numpy view is a view of the copied buffer.

    Args:
        obj: what to copy.
        shared: objects to reference, not copy (with everything reachable only from them).

    Returns:
        The copy.

    Raises:
        TypeError: something in ``obj`` cannot be deep-copied (a C extension object without
            copy support, e.g. a warm-started QP solver's workspace).
    """
    shared = tuple(shared)
    memo: dict[int, Any] = {id(s): s for s in shared}
    shared_ids = {id(s) for s in shared}
    outside = {id(a) for s in shared for a in _walk(s, set())}
    for array in _walk(obj, shared_ids):
        if id(array) in memo:
            continue
        owner = _owner(array)
        if owner is None or id(owner) in outside:
            memo[id(array)] = array  # memory that is not ours to copy: keep the reference
            continue
        if id(owner) not in memo:
            memo[id(owner)] = copy.deepcopy(owner, memo)
        if array is owner:
            continue
        new_owner = memo[id(owner)]
        if array.dtype == object or not (owner.flags.c_contiguous or owner.flags.f_contiguous):
            raise TypeError(f"cannot rebuild a view of dtype {array.dtype} on a copied buffer")
        offset = array.__array_interface__["data"][0] - owner.__array_interface__["data"][0]
        try:
            view = np.ndarray(
                array.shape, array.dtype, buffer=new_owner, offset=offset, strides=array.strides
            )
        except (ValueError, BufferError) as exc:
            raise TypeError(f"cannot rebuild a view on a copied buffer: {exc}") from exc
        view.flags.writeable = bool(array.flags.writeable)
        memo[id(array)] = view
    return copy.deepcopy(obj, memo)
