"""The controllers of the map: ``id``, then ``apc`` with every projection method the controller
offers, each with and without the disturbance estimate when the controller has that option, and
``mpc`` (the paper's ``orthogonal`` with ``balance='mpc'``: :mod:`apc_controller.balance_mpc`),
which is not in the default map (its trials take 10-50 times longer: ``--controllers mpc``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from apc_controller import controller as controller_module
from apc_controller import controller_params
from apc_controller.controller_config import ControllerConfig

__all__ = [
    "ESTIMATE_PARAMETER",
    "ControllerVariant",
    "available_variants",
    "estimate_field",
    "method_choices",
    "variant_table",
]

ESTIMATE_PARAMETER = "apc.use_disturbance_estimate"


@dataclass(frozen=True)
class ControllerVariant:
    """One controller of the map.

    Attributes:
        name: ``id``, ``<method>`` or ``<method>+est``.
        mode: ``id`` or ``apc``.
        method: projection method (``apc`` only).
        estimate: disturbance estimate on/off; None when the controller has no such option.
        balance: ``none`` or ``mpc`` (``ControllerConfig.balance``).
        default: in the map when no controllers are named.
    """

    name: str
    mode: str
    method: str | None = None
    estimate: bool | None = None
    balance: str = "none"
    default: bool = True

    def apply(self, base: ControllerConfig) -> ControllerConfig:
        """``base`` with this variant's mode, method and estimate flag."""
        changes: dict[str, Any] = {"mode": self.mode, "balance": self.balance}
        if self.method is not None:
            changes["apc_method"] = self.method
        field_name = estimate_field()
        if field_name is not None:
            changes[field_name] = bool(self.estimate)
        return replace(base, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def method_choices() -> tuple[str, ...]:
    """Projection methods the controller accepts now (its ``apc.method`` parameter choices)."""
    for spec in controller_params.PARAMETERS:
        if spec.name == "apc.method" and spec.choices:
            return tuple(spec.choices)
    return tuple(getattr(controller_module, "METHODS", ("orthogonal",)))


def estimate_field() -> str | None:
    """The ControllerConfig field of ``apc.use_disturbance_estimate``; None if it does not exist."""
    names = {f.name for f in fields(ControllerConfig)}
    for spec in controller_params.PARAMETERS:
        if spec.name == ESTIMATE_PARAMETER and spec.field in names:
            return spec.field
    return None


def available_variants() -> list[ControllerVariant]:
    """``id``, then ``apc`` with every method, each with and without the estimate if it exists,
    then ``mpc``.

    ``id`` never projects, so the estimate (which only enters the ZMP-plane) does not change it
    and ``id`` is swept once.
    """
    has_estimate = estimate_field() is not None
    out = [ControllerVariant("id", "id", None, False if has_estimate else None)]
    for method in method_choices():
        out.append(ControllerVariant(method, "apc", method, False if has_estimate else None))
        if has_estimate:
            out.append(ControllerVariant(f"{method}+est", "apc", method, True))
    out.append(ControllerVariant("mpc", "apc", "orthogonal", False if has_estimate else None,
                                 balance="mpc", default=False))  # fmt: skip
    return out


def variant_table() -> dict[str, ControllerVariant]:
    """Variant name -> variant, in :func:`available_variants` order."""
    return {v.name: v for v in available_variants()}
