"""The pieces a pipeline step is made of.

A :class:`Step` is declared once (``pipeline/steps.py``): its name, the sensor roles it
needs, the earlier steps it needs or can use, the configuration section it reads, the
rasters it writes and a version.  Its function receives a :class:`StepContext` and returns
a :class:`StepOutput`; it never writes files (the runner does, atomically).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from phenofuse.capture import Capture
from phenofuse.config import CameraConfig, QcParams, RigConfig
from phenofuse.io.images import InputError, image_issues
from phenofuse.pipeline.inputs import Inputs, camera_group, jsonable, rig_relative
from phenofuse.qc import Qc

#: Organs of the trait table (docs/data-format.md#the-trait-table).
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
    qc : list of Qc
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
    qc: list[Qc] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    frame: dict[str, Any] | None = None
    files: dict[str, Any] = field(default_factory=dict)


class StepSkipped(Exception):
    """Raised by a step that has nothing to do for this capture (not an error)."""

    def __init__(self, reason: str, message: str, fix: str = ""):
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.fix = fix


class CameraView:
    """One ``[cameras.NAME]`` table as a step sees it: reading a field records its group
    (``camera:NAME:pose``, ``...:intrinsics``, ``...:band``; see
    :data:`~phenofuse.pipeline.inputs.CAMERA_GROUPS`)."""

    def __init__(self, name: str, camera: CameraConfig, record: Callable[[str], None]):
        self._name = name
        self._camera = camera
        self._record = record

    def __getattr__(self, attribute: str) -> Any:
        group = camera_group(attribute)
        if group is not None:
            self._record(f"camera:{self._name}:{group}")
        return getattr(self._camera, attribute)


class _Cameras(Mapping):
    """``rig.cameras`` as a step sees it: a mapping of :class:`CameraView`."""

    def __init__(self, cameras: dict[str, CameraConfig], record: Callable[[str], None]):
        self._cameras = cameras
        self._record = record

    def __getitem__(self, name: str) -> CameraView:
        return CameraView(name, self._cameras[name], self._record)

    def __iter__(self) -> Iterator[str]:
        return iter(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    def __contains__(self, name: object) -> bool:
        return name in self._cameras


class RigView:
    """The rig as a step sees it: every field and camera it reads is recorded.

    Methods and derived properties of :class:`~phenofuse.config.RigConfig` (``bands()``,
    ``rgb_camera()``, ``reference``) read only the rig layout, which is part of every key.
    """

    def __init__(self, rig: RigConfig, record: Callable[[str], None]):
        self._rig = rig
        self._record = record
        self.cameras = _Cameras(rig.cameras, record)

    def __getattr__(self, name: str) -> Any:
        if name in RigConfig.model_fields:
            self._record(f"rig:{name}")
        return getattr(self._rig, name)


class CaptureView:
    """The capture as a step sees it: its time, site, exposures, gains, ILS record and image
    metadata are recorded when read; its identity and sensor list are free (they are part of
    every key)."""

    def __init__(self, capture: Capture, ctx: StepContext):
        self._capture = capture
        self._ctx = ctx

    capture_id = property(lambda self: self._capture.capture_id)
    plot_id = property(lambda self: self._capture.plot_id)
    kind = property(lambda self: self._capture.kind)
    line = property(lambda self: self._capture.line)
    images = property(lambda self: self._capture.images)
    sensors = property(lambda self: self._capture.sensors)

    def has(self, *sensors: str) -> bool:
        """True when the capture has an image for every named sensor."""
        return self._capture.has(*sensors)

    def image(self, sensor: str) -> np.ndarray:
        """The checked image (see :meth:`StepContext.image`)."""
        return self._ctx.image(sensor)

    @property
    def time(self) -> datetime:
        self._ctx.record("time")
        return self._capture.time

    @property
    def site(self):
        self._ctx.record("site")
        return self._capture.site

    @property
    def sun(self):
        self._ctx.record("time")
        self._ctx.record("site")
        return self._capture.sun

    @property
    def exposures(self) -> dict[str, float]:
        for name in self._capture.exposures:
            self._ctx.record(f"exposure:{name}")
        return self._capture.exposures

    def exposure(self, sensor: str) -> float:
        self._ctx.record(f"exposure:{sensor}")
        return self._capture.exposure(sensor)

    def gain(self, sensor: str) -> float:
        """Sensor gain of the capture (``gain_<sensor>``, 1 when absent); recorded."""
        self._ctx.record(f"gain:{sensor}")
        return self._capture.gain(sensor)

    @property
    def gains(self) -> dict[str, float]:
        """Sensor name -> gain of every sensor of the capture (1 when absent); recorded."""
        return {name: self.gain(name) for name in sorted(self._capture.images)}

    def black_level(self, sensor: str) -> float:
        """Black level in the sensor image's own metadata (DN); records the image file."""
        self._ctx.record(f"image:{sensor}")
        return self._capture.black_level(sensor)

    def ils(self):
        self._ctx.record("ils")
        return self._capture.ils()


class StepContext:
    """Everything a step function may read for one capture, recording what it reads.

    Every image, camera description, rig field, file, exposure, the time, site and ILS record
    a step touches is recorded in :attr:`reads` (name -> fingerprint, see
    :mod:`phenofuse.pipeline.inputs`); the runner keys the step's cached result on it.
    Upstream products and metadata are those of the steps the step declares (``needs`` /
    ``uses``) only, and ``context`` holds only the campaign inputs it declares.

    Attributes
    ----------
    capture : CaptureView
        The capture.
    rig : RigView
        The rig.
    params : BaseModel or None
        The step's configuration section.
    context : dict
        The declared campaign-level inputs (panel readings, weather...).
    qc : list of Qc
        Problems the accessors met (e.g. a saturated image); they flag the step's traits.
    reads : dict
        Input name -> fingerprint of everything read so far.
    """

    def __init__(
        self,
        capture: Capture,
        rig: RigConfig,
        params: BaseModel | None,
        qc_params: QcParams,
        upstream: dict[str, Any] | None = None,
        upstream_meta: dict[str, dict] | None = None,
        context: dict[str, Any] | None = None,
        timezone: str = "UTC",
    ):
        self.inputs = Inputs(capture, rig, qc_params, timezone)
        self.reads: dict[str, Any] = {}
        self.capture = CaptureView(capture, self)
        self.rig = RigView(rig, self.record)
        self.params = params
        self.qc_params = qc_params
        self.upstream = dict(upstream or {})
        self.upstream_meta = dict(upstream_meta or {})
        self.context = dict(context or {})
        self.qc: list[Qc] = []
        self._timezone = timezone

    def record(self, name: str) -> None:
        """Record that the step read the input called ``name``."""
        if name not in self.reads:
            self.reads[name] = jsonable(self.inputs.fingerprint(name))

    @property
    def timezone(self) -> str:
        """The site's time zone (local dates of captures)."""
        self.record("timezone")
        return self._timezone

    def warn(self, qc: Qc) -> None:
        """Add a problem (once) that flags the step's traits."""
        if qc not in self.qc:
            self.qc.append(qc)

    def camera(self, name: str) -> CameraView:
        """A camera's description from rig.toml (the field groups read are recorded)."""
        return self.rig.cameras[name]

    def file(self, path: str | Path) -> Path:
        """A file the step reads (model, calibration...): its content enters the key."""
        path = Path(path).resolve()
        self.record(f"file:{path}")
        return path

    def rig_file(self, name: str) -> Path | None:
        """The file named by a rig.toml field (``ddtm``, ``response``), resolved against
        rig.toml's folder (recorded with its content)."""
        return rig_relative(self.inputs.rig, getattr(self.rig, name))

    def has_product(self, name: str) -> bool:
        """True when a declared upstream step wrote that raster for this capture."""
        return name in self.upstream

    def image(self, sensor: str) -> np.ndarray:
        """A sensor image, checked: black/constant images raise :class:`InputError`;
        saturation is recorded as a warning that flags the step's traits."""
        self.record(f"image:{sensor}")
        self.record("qc")
        cam = self.rig.cameras.get(sensor)
        if sensor in self.inputs.capture.exposures:
            self.record(f"exposure:{sensor}")
        arr = self.inputs.capture.image(sensor)
        max_dn = cam.max_dn if cam is not None else None
        for reason, message in image_issues(
            arr,
            max_dn,
            sensor,
            self.qc_params.saturated_fraction_max,
            self.qc_params.black_fraction_max,
        ):
            if reason.startswith(("black:", "nonfinite:")):
                raise InputError(reason, f"{self.inputs.capture.images[sensor]}: {message}")
            self.warn(Qc(reason, message))
        return arr

    def product(self, name: str) -> Any:
        """A raster written by a declared upstream step (loaded from the capture folder if
        cached)."""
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
        Raster products written as ``<name>.tif`` and JSON files written as ``<name>.json``;
        ``<placeholder>`` stands for a sensor name (``aligned_<sensor>``, ``<left>/depth``).
        A step that returns anything else fails (:meth:`undeclared_outputs`).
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
    traits : tuple of str
        The traits it makes (names of the vocabulary, ``brf_<nm>`` style for families): a
        capture it cannot run on gets a ``not_applicable:<step>`` qc record naming them and
        the missing input.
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
    traits: tuple[str, ...] = ()

    def undeclared_outputs(self, out: StepOutput) -> list[str]:
        """Rasters (``name``) and files (``name.json``) of ``out`` that ``outputs`` does not
        declare."""
        patterns = [_output_pattern(o) for o in self.outputs]
        names = list(out.rasters) + [f"{n}.json" for n in out.files]
        return [n for n in names if not any(p.fullmatch(n) for p in patterns)]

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


#: How each sensor role is named in a message.
ROLE_NAMES = {
    "master": "the master camera",
    "rgb": "an RGB camera",
    "stereo_left": "the stereo pair ([stereo] of rig.toml)",
    "stereo_right": "the stereo pair ([stereo] of rig.toml)",
    "thermal": "a thermal camera",
}


def missing_inputs(step: Step, capture: Capture, rig: RigConfig) -> str:
    """Why ``step`` cannot run on ``capture``: for each alternative of sensor roles, the role
    the rig lacks or the sensor whose image the capture lacks (one sentence)."""
    reasons = []
    for alternative in step.sensors:
        parts = []
        for role in alternative:
            name = resolve_role(role, rig)
            if name is None:
                what = ROLE_NAMES.get(role, role).removeprefix("the ").removeprefix("a ")
                what = what.removeprefix("an ")
                parts.append(f"the rig has no {what}")
            elif not capture.has(name):
                parts.append(f"this capture has no {name} image")
        if parts:
            needed = " + ".join(dict.fromkeys(ROLE_NAMES.get(r, r) for r in alternative))
            reasons.append(f"{needed} ({'; '.join(dict.fromkeys(parts))})")
    return " or ".join(reasons)


def _output_pattern(declared: str) -> re.Pattern:
    """``aligned_<sensor>`` -> a regular expression matching ``aligned_ms550``."""
    parts = re.split(r"<[a-z_]+>", declared)
    return re.compile(r"[a-z][a-z0-9_]*".join(re.escape(p) for p in parts))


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
