"""The package's modes as enums: what a config value or a result field may be, in one place.

Each is a ``str`` enum, so a member equals, hashes and prints as its value (``Frame.BODY == "body"``,
``f"{Method.SINGLE}"`` is ``single``): configs, CSV, JSON and messages keep their plain strings.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["Frame", "Method", "Mode", "Shooting"]


class Mode(str, Enum):
    """Base of the package's modes: a str whose text is its value (Python 3.11 prints plain mixins as ``Cls.X``)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class Frame(Mode):
    """The frame a tip wrench is given in (docs/model.md, Conventions)."""

    BASE = "base"
    BODY = "body"


class Shooting(Mode):
    """``solver.shooting``: single shooting where it can resolve the step (auto), or always multiple shooting."""

    AUTO = "auto"
    MULTIPLE = "multiple"


class Method(Mode):
    """The shooting method that solved a step (``Diagnostics.method``)."""

    SINGLE = "single"
    MULTIPLE = "multiple"
