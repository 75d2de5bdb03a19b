"""The pieces a pipeline step is made of.

A :class:`Step` is declared once (``pipeline/steps.py``): its name, the sensor roles it
needs, the earlier steps it needs or can use, the configuration section it reads, the
rasters it writes and a version.  Its function receives a :class:`StepContext` and returns
a :class:`StepOutput`; it never writes files (the runner does, atomically).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from phenofuse.capture import Capture
from phenofuse.config import QcParams, RigConfig
from phenofuse.io.images import InputError, image_issues

#: Organs of the trait table (DESIGN.md).
ORGANS = ("image", "plant", "leaves", "sunny_leaves", "shady_leaves", "ears")


@dataclass(frozen=True)
class TraitValue:
    """One trait record: trait / method / scale (unit) / value, MIAPPE style."""

    organ: str
    trait: str
    value: float
    unit: str
    method: str
    qc: str = ""

    def __post_init__(self) -> None:
        if self.organ not in ORGANS:
            raise ValueError(f"organ {self.organ!r} not one of {ORGANS}")


@dataclass
class StepOutput:
    """What a step returns.

    Attributes
    ----------
    rasters : dict
        Product name -> array (or list of 2-D pages); written as ``<name>.tif`` in the
        capture folder and given to later steps.
    traits : list of TraitValue
        Trait records.
    qc : list of (reason, message)
        Problems that did not stop the step (they flag its traits).
    meta : dict
        JSON-serialisable facts for ``qc.json`` (thresholds used, factors, ...).
    frame : dict or None
        ``{"reference": sensor, "crop": [x0, y0, x1, y1]}`` when the step defines the frame of
        its rasters.
    files : dict
        Name -> JSON-serialisable object written as ``<name>.json`` (e.g. ``ears``).
    """

    rasters: dict[str, Any] = field(default_factory=dict)
    traits: list[TraitValue] = field(default_factory=list)
    qc: list[tuple[str, str]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    frame: dict[str, Any] | None = None
    files: dict[str, Any] = field(default_factory=dict)


class StepSkipped(Exception):
    """Raised by a step that has nothing to do for this capture (not an error)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
        self.message = message


@dataclass
class StepContext:
    """Everything a step function may read for one capture."""

    capture: Capture
    rig: RigConfig
    params: BaseModel | None
    qc_params: QcParams
    upstream: dict[str, Any] = field(default_factory=dict)
    upstream_meta: dict[str, dict] = field(default_factory=dict)
    warnings: list[tuple[str, str]] = field(default_factory=list)
    context: dict[str, Any] = field(default_factory=dict)
    timezone: str = "UTC"

    def has_product(self, name: str) -> bool:
        """True when an earlier step wrote that raster for this capture."""
        return name in self.upstream

    def image(self, sensor: str) -> np.ndarray:
        """A sensor image, checked: black/constant images raise :class:`InputError`;
        saturation is recorded as a warning that flags the step's traits."""
        arr = self.capture.image(sensor)
        cam = self.rig.cameras.get(sensor)
        max_dn = cam.max_dn if cam is not None else None
        for reason, message in image_issues(
            arr,
            max_dn,
            sensor,
            self.qc_params.saturated_fraction_max,
            self.qc_params.black_fraction_max,
        ):
            if reason.startswith(("black:", "nonfinite:")):
                raise InputError(reason, f"{self.capture.images[sensor]}: {message}")
            if (reason, message) not in self.warnings:
                self.warnings.append((reason, message))
        return arr

    def product(self, name: str) -> Any:
        """A raster written by an earlier step (loaded from the capture folder if cached)."""
        value = self.upstream[name]
        return value() if callable(value) else value


@dataclass(frozen=True)
class Step:
    """Declaration of one pipeline step.

    Attributes
    ----------
    name : str
        Step name (``--only NAME``).
    func : callable
        ``func(ctx: StepContext) -> StepOutput``.
    sensors : tuple of tuple of str
        Alternatives of sensor roles; the step runs when the capture has every sensor of at
        least one alternative. Roles: a sensor name, or ``master``, ``rgb``, ``stereo_left``,
        ``stereo_right``, ``thermal``.
    needs : tuple of str
        Earlier steps that must have succeeded.
    uses : tuple of str
        Earlier steps whose products are used when available.
    section : str or None
        Configuration table the step reads (its parameters and the cache key).
    outputs : tuple of str
        Raster products written as ``<name>.tif``.
    kinds : tuple of str
        Capture kinds the step applies to. Panel captures run before canopy captures.
    context : tuple of str
        Campaign-level inputs the step reads (``ctx.context[name]``), made by the runner from
        the panel captures: ``panel_config``, ``panels``, ``panel_corrections``. They enter the
        cache key.
    version : str
        Bump when the algorithm changes: part of the cache key.
    description : str
        One line for ``phenofuse steps``.
    """

    name: str
    func: Callable[[StepContext], StepOutput]
    sensors: tuple[tuple[str, ...], ...] = ()
    needs: tuple[str, ...] = ()
    uses: tuple[str, ...] = ()
    section: str | None = None
    outputs: tuple[str, ...] = ()
    kinds: tuple[str, ...] = ("canopy",)
    context: tuple[str, ...] = ()
    version: str = "1"
    description: str = ""

    def resolve_sensors(self, capture: Capture, rig: RigConfig) -> tuple[str, ...] | None:
        """The sensors this step would use for the capture, or None when it cannot run."""
        if capture.kind not in self.kinds:
            return None
        if not self.sensors:
            return ()
        for alternative in self.sensors:
            names = tuple(resolve_role(role, rig) for role in alternative)
            if all(n is not None and capture.has(n) for n in names):
                return names
        return None


def resolve_role(role: str, rig: RigConfig) -> str | None:
    """Sensor name of a role (``master``, ``rgb``, ``stereo_left``...) in this rig."""
    if role == "master":
        return rig.master if rig.master in rig.cameras else None
    if role == "rgb":
        return rig.rgb_camera()
    if role in ("stereo_left", "stereo_right"):
        return None if rig.stereo is None else getattr(rig.stereo, role.split("_")[1])
    if role == "thermal":
        names = [n for n, c in rig.cameras.items() if c.kind == "thermal"]
        return names[0] if names else None
    return role if role in rig.cameras else None
