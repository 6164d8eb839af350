"""The exceptions of all three packages: one base, specific subclasses that carry context."""

from __future__ import annotations


class ApcError(Exception):
    """Base of every error this package raises on purpose."""


class ConfigError(ApcError, ValueError):
    """A configuration value is out of range; the message names field, value and bound."""


class FrameNotFoundError(ApcError, KeyError):
    """A link or joint name is not in the robot model."""

    def __init__(self, name: str, valid: list[str] | tuple[str, ...]) -> None:
        self.name = name
        self.valid = tuple(valid)
        super().__init__(f"'{name}' is not in the model; valid names: {', '.join(self.valid)}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return self.args[0]


class MissingDependencyError(ApcError, ImportError):
    """A feature needs a package that is not installed; the message names what to install."""
