"""The two building blocks of every configuration model: :class:`Section` and :func:`field`.

This module imports nothing of phenofuse, so stage parameter models (``phenofuse.params.*``)
and the file models (:mod:`phenofuse.config`) can both build on it without an import cycle.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


def field(default: Any = ..., description: str = "", unit: str | None = None, **kwargs: Any):
    """A pydantic ``Field`` carrying a one-line description and a unit.

    Parameters
    ----------
    default
        Default value (``...`` for a required field).
    description
        One line shown by ``phenofuse config defaults`` and in the JSON Schema.
    unit
        Physical unit of the value (``"m"``, ``"s"``, ``"px"``, ``"°C"``...), or ``None``
        for dimensionless values and names.
    """
    extra = dict(kwargs.pop("json_schema_extra", {}) or {})
    if unit is not None:
        extra["unit"] = unit
    return Field(default, description=description, json_schema_extra=extra or None, **kwargs)


class Section(BaseModel):
    """Base of every configuration table: unknown keys are kept (the contract allows more
    keys) and reported as warnings by ``phenofuse validate``."""

    model_config = ConfigDict(extra="allow", validate_assignment=True)
