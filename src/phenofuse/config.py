"""Configuration models for ``campaign.toml`` and ``rig.toml``.

Every field has a default (where one makes sense), a unit and a one-line description;
``phenofuse config defaults`` prints them and ``phenofuse config schema`` prints the JSON
Schema.  The minimal files of the data contract (``docs/data-format.md``) load unchanged.

Stage parameters (``[plant]``, ``[qc]``, ...) are pydantic models too; each stage of the
pipeline receives only its own section, never the whole configuration.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import Any, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import BaseModel, PrivateAttr, field_validator, model_validator

from phenofuse.params.agronomy import AnalysisParams
from phenofuse.params.base import Section, field
from phenofuse.params.ears import EarParams
from phenofuse.params.organs import OrganParams
from phenofuse.params.plant import PlantMaskParams
from phenofuse.params.qc import QcParams
from phenofuse.params.radiometry import RadiometryParams
from phenofuse.params.registration import RegistrationParams
from phenofuse.params.stereo import StereoParams
from phenofuse.params.study import StudyParams
from phenofuse.params.traits import TraitParams

__all__ = [
    "CameraConfig",
    "CampaignConfig",
    "EarParams",
    "OrganParams",
    "PanelConfig",
    "PlantMaskParams",
    "QcParams",
    "RadiometryParams",
    "RegistrationParams",
    "RigConfig",
    "Section",
    "SiteConfig",
    "StereoParams",
    "TraitParams",
    "field",
    "iter_fields",
]

#: Default sensor names of the thesis rig (docs/methods/README.md#the-thesis-rig), bands ascending.
DEFAULT_SENSORS = (
    "rgb_left",
    "rgb_right",
    "ms490",
    "ms550",
    "ms680",
    "ms720",
    "ms800",
    "ms900",
    "thermal",
)

SENSOR_NAME_PATTERN = r"^[a-z][a-z0-9_]*$"

#: Longest file or folder name the usual file systems allow (bytes, UTF-8).
NAME_MAX = 255


def path_problem(value: str) -> str | None:
    """Why ``value`` cannot name a file at all, or None when it can (existing or not).

    Parameters
    ----------
    value
        A path as written in a configuration key or a manifest cell.

    Returns
    -------
    str or None
        ``"it contains a NUL character"``, ``"its name ... is longer than 255 bytes"`` or
        ``"~user cannot be expanded"``: the operating system would raise instead of saying
        the file does not exist.
    """
    if "\x00" in value:
        return "it contains a NUL character"
    for part in Path(value).parts:
        if len(part.encode("utf-8", "replace")) > NAME_MAX:
            return f"its name {part[:20]}... is longer than {NAME_MAX} bytes"
    try:
        Path(value).expanduser()
    except RuntimeError:
        return f"{value.split('/')[0]} cannot be expanded (no such user or home folder)"
    return None


def _usable_path(value: str | None) -> str | None:
    """Field validator of the keys that name a file: :func:`path_problem` as a ValueError."""
    problem = None if value is None else path_problem(value)
    if problem:
        raise ValueError(f"not a usable path: {problem}")
    return value


# --------------------------------------------------------------------------------------
# rig.toml
# --------------------------------------------------------------------------------------


class CameraConfig(Section):
    """One sensor of the rig (``[cameras.NAME]``)."""

    kind: Literal["rgb", "mono", "thermal"] = field(
        description="Sensor kind: rgb (H x W x 3), mono (one band) or thermal (°C float image)"
    )
    width: int = field(description="Image width", unit="px", gt=0)
    height: int = field(description="Image height", unit="px", gt=0)
    bit_depth: int | None = field(
        None,
        description="Bits per sample of the raw digital numbers; None for float images "
        "(thermal in °C)",
        unit="bit",
        ge=1,
        le=32,
    )
    fx: float | None = field(
        None, description="Focal length along x; derived from hfov_deg when absent", unit="px", gt=0
    )
    fy: float | None = field(
        None, description="Focal length along y; derived from vfov_deg when absent", unit="px", gt=0
    )
    cx: float | None = field(
        None, description="Principal point x; width / 2 when absent", unit="px"
    )
    cy: float | None = field(
        None, description="Principal point y; height / 2 when absent", unit="px"
    )
    distortion: list[float] = field(
        default_factory=lambda: [0.0] * 5,
        description="OpenCV distortion coefficients k1 k2 p1 p2 k3 [k4 k5 k6 ...]",
    )
    hfov_deg: float | None = field(
        None,
        description="Horizontal field of view; derived from fx when absent",
        unit="deg",
        gt=0,
        lt=180,
    )
    vfov_deg: float | None = field(
        None,
        description="Vertical field of view; derived from fy when absent",
        unit="deg",
        gt=0,
        lt=180,
    )
    band_nm: float | None = field(
        None, description="Centre wavelength of a mono camera's filter", unit="nm", gt=0
    )
    bandwidth_nm: float = field(
        10.0, description="Full width of the filter (ideal rectangular filter)", unit="nm", gt=0
    )
    filter_curve: str | None = field(
        None,
        description="Optional CSV wavelength_nm,transmittance of the measured filter "
        "(relative to rig.toml)",
    )
    position_mm: list[float] = field(
        default_factory=lambda: [0.0, 0.0, 0.0],
        description="Camera centre in the master camera frame (x right, y down, z forward)",
        unit="mm",
        min_length=3,
        max_length=3,
    )
    rotation_deg: list[float] = field(
        default_factory=lambda: [0.0, 0.0, 0.0],
        description="Rotation of this camera relative to the master about x, y, z, applied "
        "in that order",
        unit="deg",
        min_length=3,
        max_length=3,
    )
    position_sd_mm: list[float] | None = field(
        None,
        description="Standard deviation of position_mm (x, y, z) from the pose calibration "
        "(written by phenofuse calibrate poses / all; information, not used by the pipeline)",
        unit="mm",
        min_length=3,
        max_length=3,
    )
    rotation_sd_deg: list[float] | None = field(
        None,
        description="Standard deviation of rotation_deg (about x, y, z) from the pose "
        "calibration (written by phenofuse calibrate poses / all; information)",
        unit="deg",
        min_length=3,
        max_length=3,
    )
    response_model: Literal["linear", "polynomial"] = field(
        "linear", description="Camera response DN = sum(c_k * Hlens^k, k = 1..n)"
    )
    response_coefficients: list[float] | None = field(
        None,
        description="Response coefficients c_1..c_n of DN = f(Hlens), Hlens in J m-2 "
        "(ILS band integral convention)",
    )
    emissivity: float = field(
        0.98, description="Emissivity assumed by a thermal camera's temperature output", gt=0, le=1
    )
    channel_gains: list[float] | None = field(
        None,
        description="RGB cameras: digital numbers of the R, G, B channels for a white "
        "(flat-spectrum) target in daylight at equal exposure, any common scale (e.g. from a "
        "grey card). Dividing by them gives relative reflectance, on which the thesis' Excess "
        "Red threshold holds; None: the threshold adapts to the image (Otsu)",
        min_length=3,
        max_length=3,
    )
    # Camera model: raw DN -> the DN of the response curve (docs/methods/radiometry.md#camera-model)
    black_level: float | Literal["metadata"] = field(
        0.0,
        description="Black level (dark offset) subtracted from every raw DN before the "
        "response curve; 'metadata' = the BlackLevel TIFF tag of each image (MicaSense, DNG)",
        unit="DN",
    )
    dark_current_dn_s: float = field(
        0.0,
        description="Dark signal per second of exposure, subtracted with the black level: "
        "DN - black_level - dark_current_dn_s * t",
        unit="DN s-1",
        ge=0,
    )
    vignetting_polynomial: list[float] | None = field(
        None,
        description="Radial vignetting: relative sensitivity v(r) = 1 + sum(k_i * r^i, "
        "i = 1..n), r the distance to vignetting_center_px (MicaSense VignettingPolynomial "
        "k_1..k_6); the DN is divided by v. None = no radial vignetting",
        unit="px^-i",
        min_length=1,
    )
    vignetting_center_px: list[float] | None = field(
        None,
        description="Centre (x, y) of vignetting_polynomial; None = the principal point",
        unit="px",
        min_length=2,
        max_length=2,
    )
    flat_field: str | None = field(
        None,
        description="TIFF of the camera's relative sensitivity, same size as its images (e.g. "
        "the dark-subtracted mean image of a uniform, evenly lit target), relative to "
        "rig.toml; normalised to 1 at the image centre; the DN is divided by it. Exclusive "
        "with vignetting_polynomial",
    )
    row_gradient: list[float] | None = field(
        None,
        description="Row gradient (a2, a3) of a rolling shutter as MicaSense gives it "
        "(RadiometricCalibration[1:3]): row y's relative sensitivity is 1 + a2 * y / t - "
        "a3 * y, t the exposure (a2 in s px-1, a3 in px-1); None = none",
        unit="s px-1, px-1",
        min_length=2,
        max_length=2,
    )
    saturation_dn: float | None = field(
        None,
        description="Raw DN at which the sensor saturates; None = 2^bit_depth - 1 (12-bit "
        "data left-justified in 16 bits saturate at 65520)",
        unit="DN",
        gt=0,
    )

    @field_validator("filter_curve", "flat_field")
    @classmethod
    def _files(cls, value: str | None) -> str | None:
        return _usable_path(value)

    @field_validator("distortion")
    @classmethod
    def _distortion_length(cls, value: list[float]) -> list[float]:
        if len(value) not in (4, 5, 8, 12, 14):
            raise ValueError(
                f"expected 4, 5, 8, 12 or 14 OpenCV coefficients (k1 k2 p1 p2 k3 ...), "
                f"got {len(value)}"
            )
        return value

    @model_validator(mode="after")
    def _kind_rules(self) -> CameraConfig:
        if self.fx is None and self.hfov_deg is None:
            raise ValueError("give the focal length fx (px) or the field of view hfov_deg")
        if self.kind != "thermal" and self.bit_depth is None:
            raise ValueError(f"a {self.kind} camera needs bit_depth (bits per raw sample)")
        if self.kind == "mono" and self.band_nm is None:
            raise ValueError("a mono camera needs band_nm (centre wavelength of its filter)")
        if self.channel_gains is not None:
            if self.kind != "rgb":
                raise ValueError("channel_gains is for rgb cameras only")
            if min(self.channel_gains) <= 0:
                raise ValueError(f"channel_gains must be > 0, got {self.channel_gains}")
        self._camera_model_rules()
        return self

    def _camera_model_rules(self) -> None:
        """The DN model (black level, dark current, vignetting, row gradient)."""
        modelled = (
            self.black_level != 0.0
            or self.dark_current_dn_s
            or self.vignetting_polynomial is not None
            or self.flat_field
            or self.row_gradient is not None
            or self.saturation_dn is not None
        )
        if self.kind == "thermal" and modelled:
            raise ValueError(
                "black_level, dark_current_dn_s, vignetting, row_gradient and saturation_dn "
                "are for cameras of raw digital numbers, not thermal (°C) cameras"
            )
        if isinstance(self.black_level, float) and not (
            math.isfinite(self.black_level) and self.black_level >= 0
        ):
            raise ValueError(f"black_level must be >= 0 DN or 'metadata', got {self.black_level}")
        if self.vignetting_polynomial is not None and self.flat_field:
            raise ValueError(
                "give either vignetting_polynomial (radial model) or flat_field (image), not both"
            )
        if self.vignetting_center_px is not None and self.vignetting_polynomial is None:
            raise ValueError("vignetting_center_px needs vignetting_polynomial")
        if self.max_dn is not None and isinstance(self.black_level, float):
            if self.black_level >= self.max_dn:
                raise ValueError(
                    f"black_level {self.black_level:g} DN is not below the full scale "
                    f"{self.max_dn:g} DN"
                )
        if self.saturation_dn is not None and self.bit_depth is not None:
            if self.saturation_dn > 2**self.bit_depth - 1:
                raise ValueError(
                    f"saturation_dn {self.saturation_dn:g} exceeds the {self.bit_depth}-bit "
                    f"full scale {2**self.bit_depth - 1}"
                )

    # Derived intrinsics -------------------------------------------------------------
    @property
    def focal_x(self) -> float:
        """Focal length along x (px), from ``fx`` or ``hfov_deg``."""
        if self.fx is not None:
            return float(self.fx)
        return self.width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def focal_y(self) -> float:
        """Focal length along y (px), from ``fy``, ``vfov_deg`` or ``fx`` (square pixels)."""
        if self.fy is not None:
            return float(self.fy)
        if self.vfov_deg is not None:
            return self.height / 2.0 / math.tan(math.radians(self.vfov_deg) / 2.0)
        return self.focal_x

    @property
    def principal_point(self) -> tuple[float, float]:
        """Principal point (cx, cy) in px."""
        cx = self.width / 2.0 if self.cx is None else float(self.cx)
        cy = self.height / 2.0 if self.cy is None else float(self.cy)
        return cx, cy

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view in degrees, given or derived."""
        h = self.hfov_deg or math.degrees(2 * math.atan(self.width / 2.0 / self.focal_x))
        v = self.vfov_deg or math.degrees(2 * math.atan(self.height / 2.0 / self.focal_y))
        return h, v

    @property
    def max_dn(self) -> float | None:
        """Largest digital number the sensor can produce (saturation), None for float images."""
        if self.bit_depth is None:
            return None
        if self.saturation_dn is not None:
            return float(self.saturation_dn)
        return float(2**self.bit_depth - 1)

    @property
    def has_dn_model(self) -> bool:
        """True when raw DN need a correction before the response curve (black level, dark
        current, vignetting, row gradient); the gain of a capture counts separately."""
        return bool(
            self.black_level != 0.0
            or self.dark_current_dn_s
            or self.vignetting_polynomial is not None
            or self.flat_field
            or self.row_gradient is not None
        )


class StereoPairConfig(Section):
    """The RGB stereo pair (``[stereo]``).

    ``phenofuse calibrate stereo`` writes the pair's calibration (intrinsics, distortion and
    the right camera's pose) into the two ``[cameras.NAME]`` tables of rig.toml itself: there
    is no separate calibration file to name here.
    """

    left: str = field("rgb_left", description="Left camera of the pair (reference of disparity)")
    right: str = field("rgb_right", description="Right camera of the pair")


class IlsConfig(Section):
    """The incident-light spectrometer (``[ils]``)."""

    range_nm: list[float] = field(
        default_factory=lambda: [350.0, 1000.0],
        description="Spectral range integrated for the total irradiance E (cloudiness index)",
        unit="nm",
        min_length=2,
        max_length=2,
    )


class RigConfig(Section):
    """``rig.toml``: every sensor of the platform, poses relative to the master camera."""

    master: str = field("ms800", description="Master camera: the reference frame of every output")
    cameras: dict[str, CameraConfig] = field(
        default_factory=dict, description="One table per sensor present, keyed by sensor name"
    )
    stereo: StereoPairConfig | None = field(None, description="The stereo pair, if any")
    rgb: str | None = field(
        None,
        description="The RGB camera of the colour tests: ear detection, the RGB plant mask and "
        "the Excess Red re-test of the organ masks; it is the one registered onto the master. "
        "None = the stereo left camera, else the first RGB camera",
    )
    ddtm: str | None = field(
        None, description="DDTM calibration file written by 'phenofuse calibrate ddtm'"
    )
    response: str | None = field(
        None, description="Response-curve file written by 'phenofuse calibrate response'"
    )
    ils: IlsConfig = field(default_factory=IlsConfig, description="Incident-light spectrometer")

    @field_validator("ddtm", "response")
    @classmethod
    def _files(cls, value: str | None) -> str | None:
        return _usable_path(value)

    @field_validator("cameras")
    @classmethod
    def _names(cls, value: dict[str, CameraConfig]) -> dict[str, CameraConfig]:
        import re

        for name in value:
            if not re.match(SENSOR_NAME_PATTERN, name):
                raise ValueError(
                    f"sensor name {name!r} must be lower case letters, digits and '_' "
                    f"(e.g. {', '.join(DEFAULT_SENSORS[:3])})"
                )
        return value

    @model_validator(mode="after")
    def _stereo_names(self) -> RigConfig:
        if self.stereo is not None:
            for side in ("left", "right"):
                name = getattr(self.stereo, side)
                if name not in self.cameras:
                    raise ValueError(
                        f"stereo.{side} = {name!r} is not a camera of the rig "
                        f"(cameras: {', '.join(self.cameras) or 'none'})"
                    )
        if self.rgb is not None:
            cam = self.cameras.get(self.rgb)
            if cam is None or cam.kind != "rgb":
                rgb = [n for n, c in self.cameras.items() if c.kind == "rgb"]
                raise ValueError(
                    f"rgb = {self.rgb!r} is not an RGB camera of the rig "
                    f"(RGB cameras: {', '.join(rgb) or 'none'})"
                )
        return self

    @property
    def reference(self) -> str | None:
        """The reference frame of the outputs: the master camera, else the left RGB camera."""
        if self.master in self.cameras:
            return self.master
        if self.stereo is not None:
            return self.stereo.left
        rgb = [n for n, c in self.cameras.items() if c.kind == "rgb"]
        return rgb[0] if rgb else next(iter(self.cameras), None)

    def bands(self) -> list[str]:
        """Mono cameras sorted by ascending band centre."""
        mono = [(c.band_nm, n) for n, c in self.cameras.items() if c.kind == "mono"]
        return [n for _, n in sorted(mono)]

    def rgb_camera(self) -> str | None:
        """The RGB camera of the colour tests (``rgb``): by default the stereo left camera,
        else the first RGB camera."""
        if self.rgb is not None:
            return self.rgb
        if self.stereo is not None and self.cameras[self.stereo.left].kind == "rgb":
            return self.stereo.left
        rgb = [n for n, c in self.cameras.items() if c.kind == "rgb"]
        return rgb[0] if rgb else None

    @classmethod
    def load(cls, path: str | Path) -> RigConfig:
        """Read and validate a ``rig.toml`` file (raises on the first problem; use
        :func:`phenofuse.validate.validate_campaign` to list them all)."""
        path = Path(path)
        with path.open("rb") as f:
            rig = cls.model_validate(tomllib.load(f))
        rig._source = path.resolve()
        return rig

    _source: Path | None = PrivateAttr(None)

    @property
    def source(self) -> Path | None:
        """The file this rig was read from, if any."""
        return self._source


# --------------------------------------------------------------------------------------
# panel.toml
# --------------------------------------------------------------------------------------


class PanelTarget(Section):
    """One reflectance target of the panel (``[targets.NAME]``): where it is (``center_mm`` /
    ``size_mm`` about the marker or QR code, or ``region_px`` per camera) and its reflectance
    (a spectrum, a spectrum file, or one value per band)."""

    center_mm: list[float] | None = field(
        None,
        description="Target centre in the panel plane; origin = marker (or QR code) centre, x "
        "along its top edge (corner 0 -> 1), y along its left edge (corner 0 -> 3); needed by "
        "kind = 'aruco' and 'qr'",
        unit="mm",
        min_length=2,
        max_length=2,
    )
    size_mm: list[float] | None = field(
        None,
        description="Target width (along x) and height (along y); needed by kind = 'aruco' "
        "and 'qr'",
        unit="mm",
        min_length=2,
        max_length=2,
    )
    region_px: dict[str, list[float]] = field(
        default_factory=dict,
        description="kind = 'region': camera name -> [x0, y0, x1, y1], the target's rectangle "
        "in that camera's own images (x1, y1 excluded)",
        unit="px",
    )
    wavelength_nm: list[float] | None = field(
        None, description="Wavelengths of the reflectance spectrum", unit="nm"
    )
    reflectance: list[float] | None = field(
        None, description="Hemispherical reflectance (0-1) at those wavelengths"
    )
    reflectance_file: str | None = field(
        None,
        description="CSV wavelength_nm,reflectance of the target's spectrum (relative to "
        "panel.toml); read into wavelength_nm / reflectance when the panel is loaded",
    )
    band_reflectance: dict[str, float] = field(
        default_factory=dict,
        description="Reflectance (0-1) per band centre in nm, e.g. {475 = 0.67, 560 = 0.69} "
        "(MicaSense panels are calibrated per band): used for a camera whose band_nm is "
        "within half its bandwidth of a key, before the spectrum",
    )

    @field_validator("reflectance_file")
    @classmethod
    def _file(cls, value: str | None) -> str | None:
        return _usable_path(value)

    @model_validator(mode="after")
    def _reflectance_given(self) -> PanelTarget:
        spectral = self.wavelength_nm is not None or self.reflectance is not None
        if spectral and (
            self.wavelength_nm is None
            or self.reflectance is None
            or len(self.wavelength_nm) != len(self.reflectance)
            or len(self.reflectance) < 2
        ):
            raise ValueError("wavelength_nm and reflectance need the same length (>= 2)")
        if not spectral and not self.reflectance_file and not self.band_reflectance:
            raise ValueError(
                "give the target's reflectance: wavelength_nm + reflectance, reflectance_file "
                "or band_reflectance"
            )
        for key, value in self.band_reflectance.items():
            try:
                nm = float(key)
            except ValueError:
                raise ValueError(
                    f"band_reflectance key {key!r} is not a wavelength in nm"
                ) from None
            if not (nm > 0 and 0 < value <= 1):
                raise ValueError(
                    f"band_reflectance {key} = {value}: wavelength must be > 0 nm and "
                    "reflectance in (0, 1]"
                )
        for camera, box in self.region_px.items():
            if len(box) != 4 or not (box[2] > box[0] >= 0 and box[3] > box[1] >= 0):
                raise ValueError(
                    f"region_px.{camera} = {box}: expected [x0, y0, x1, y1] with x1 > x0 >= 0 "
                    "and y1 > y0 >= 0"
                )
        return self

    @property
    def has_spectrum(self) -> bool:
        """True when the target has a reflectance spectrum (given or read from its file)."""
        return self.wavelength_nm is not None and self.reflectance is not None


class PanelConfig(Section):
    """``panel.toml``: the reflectance panel and how it is found in an image: an ArUco marker
    (the thesis panel, 4 targets; docs/methods/calibration.md#response-curves), a QR code (the
    MicaSense calibrated reflectance panel) or a fixed pixel region per camera
    (docs/methods/radiometry.md#panels)."""

    kind: Literal["aruco", "qr", "region"] = field(
        "aruco",
        description="How the panel is found: 'aruco' = its ArUco marker; 'qr' = its QR code "
        "(cv2.QRCodeDetector; the code plays the marker's role, marker_size_mm its side); "
        "'region' = each target's region_px in every camera",
    )
    aruco_dictionary: str = field("DICT_4X4_50", description="OpenCV ArUco dictionary name")
    marker_id: int = field(0, description="Id of the panel's ArUco marker", ge=0)
    marker_size_mm: float = field(
        50.0,
        description="Side of the ArUco marker, or of the QR code (kind = 'qr'): the unit of "
        "the targets' center_mm and size_mm",
        unit="mm",
        gt=0,
    )
    qr_text: str | None = field(
        None,
        description="kind = 'qr': regular expression the decoded QR text must contain, e.g. "
        "the panel serial 'RP02-1603036-SC'; None = any QR code",
    )
    reference_target: str = field(
        "dark_grey", description="Target used for the per-date BRF correction (thesis Ch. VII §5.4)"
    )
    targets: dict[str, PanelTarget] = field(
        default_factory=dict,
        description="Targets keyed by name (black, dark_grey, light_grey, white)",
    )

    @model_validator(mode="after")
    def _targets_located(self) -> PanelConfig:
        import re

        for name, t in self.targets.items():
            if self.kind in ("aruco", "qr") and (t.center_mm is None or t.size_mm is None):
                raise ValueError(
                    f"targets.{name}: a kind = {self.kind!r} panel needs center_mm and size_mm"
                )
            if self.kind == "region" and not t.region_px:
                raise ValueError(f"targets.{name}: a kind = 'region' panel needs region_px")
            if self.kind == "aruco" and not (t.has_spectrum or t.reflectance_file):
                raise ValueError(
                    f"targets.{name}: an ArUco panel needs the reflectance spectrum "
                    "(wavelength_nm + reflectance, or reflectance_file): "
                    "'phenofuse calibrate response' integrates it over any band"
                )
        if self.qr_text is not None:
            try:
                re.compile(self.qr_text)
            except re.error as exc:
                raise ValueError(
                    f"qr_text {self.qr_text!r} is not a regular expression: {exc}"
                ) from exc
        return self

    @classmethod
    def load(cls, path: str | Path) -> PanelConfig:
        """Read and validate ``panel.toml``; a target's ``reflectance_file`` (relative to
        ``panel.toml``) is read into its ``wavelength_nm`` / ``reflectance``.

        Raises
        ------
        ValueError
            A schema error, or a ``reflectance_file`` that is missing or unreadable.
        """
        path = Path(path)
        with path.open("rb") as f:
            data = tomllib.load(f)
        return cls.model_validate(resolve_panel_files(data, path.parent))


def resolve_panel_files(data: dict, base: Path) -> dict:
    """A copy of ``panel.toml``'s data with every target's ``reflectance_file`` read into
    ``wavelength_nm`` / ``reflectance`` (CSV ``wavelength_nm,reflectance``).

    Raises
    ------
    ValueError
        The file is missing or not such a CSV (names the target and the file).
    """
    from phenofuse.io.spectra import SpectrumError, read_spectrum_csv

    out = dict(data)
    targets = data.get("targets")
    if not isinstance(targets, dict):
        return out
    out["targets"] = {}
    for name, t in targets.items():
        if isinstance(t, dict) and t.get("reflectance_file") and "wavelength_nm" not in t:
            problem = path_problem(str(t["reflectance_file"]))
            if problem:
                raise ValueError(f"targets.{name}.reflectance_file: not a usable path: {problem}")
            p = Path(str(t["reflectance_file"])).expanduser()
            p = p if p.is_absolute() else base / p
            try:
                spectrum = read_spectrum_csv(p, ("wavelength_nm", "reflectance"))
            except SpectrumError as exc:
                raise ValueError(f"targets.{name}.reflectance_file: {exc}") from exc
            t = {
                **t,
                "wavelength_nm": [float(v) for v in spectrum.wavelength_nm],
                "reflectance": [float(v) for v in spectrum.values],
            }
        out["targets"][name] = t
    return out


# --------------------------------------------------------------------------------------
# campaign.toml
# --------------------------------------------------------------------------------------


class CampaignInfo(Section):
    """``[campaign]``."""

    name: str = field(description="Campaign name, used in the report and the trait records")
    description: str = field("", description="Free text shown in the report")


class SiteConfig(Section):
    """``[site]``: where the trial is (sun position, thermal time)."""

    latitude: float = field(description="Latitude, north positive", unit="deg", ge=-90, le=90)
    longitude: float = field(description="Longitude, east positive", unit="deg", ge=-180, le=180)
    elevation_m: float = field(0.0, description="Elevation above sea level", unit="m")
    timezone: str = field("UTC", description="IANA time zone name, e.g. Europe/Brussels")

    @field_validator("timezone")
    @classmethod
    def _tz(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError, OSError) as exc:  # OSError: a long name
            raise ValueError(
                f"unknown time zone {value!r}: use an IANA name such as 'Europe/Brussels'"
            ) from exc
        return value


class PathsConfig(Section):
    """``[paths]``: input files (relative to campaign.toml) and the output folder."""

    rig: str = field("rig.toml", description="Rig description (cameras, poses, calibration)")
    captures: str = field("captures.csv", description="Capture manifest, one row per capture")
    plots: str = field("plots.csv", description="Plot table: trial, block, treatment, factors")
    output: str = field("results", description="Output folder (created if needed)")
    weather: str | None = field(None, description="Optional weather table (CWSI, thermal time)")
    references: str | None = field(
        None, description="Optional destructive references (LAI, dry matter, %N, ...)"
    )
    panel: str | None = field(None, description="Optional reflectance panel spectra (panel.toml)")

    @field_validator("rig", "captures", "plots", "output", "weather", "references", "panel")
    @classmethod
    def _files(cls, value: str | None) -> str | None:
        return _usable_path(value)


class ProcessingConfig(Section):
    """``[processing]``: how the campaign is run."""

    workers: int | None = field(
        None, description="Worker processes of the local executor; None = number of cores", ge=1
    )
    scheduler: str | None = field(
        None, description="Dask scheduler address (tcp://host:8786); None = local executor"
    )
    progress: bool = field(True, description="Show a progress bar on the terminal")


class CampaignConfig(Section):
    """``campaign.toml``: the one configuration file of a campaign run."""

    campaign: CampaignInfo = field(description="Campaign name and description")
    site: SiteConfig = field(description="Where the trial is")
    paths: PathsConfig = field(default_factory=PathsConfig, description="Input and output paths")
    processing: ProcessingConfig = field(
        default_factory=ProcessingConfig, description="Executor and progress options"
    )
    qc: QcParams = field(default_factory=QcParams, description="Input sanity checks")
    plant: PlantMaskParams = field(
        default_factory=PlantMaskParams, description="Plant / background mask"
    )
    stereo: StereoParams = field(
        default_factory=StereoParams,
        description="Stereo depth, height and 3-D traits",
    )
    ears: EarParams = field(
        default_factory=EarParams,
        description="Wheat-ear detection, masks and density",
    )
    registration: RegistrationParams = field(
        default_factory=RegistrationParams,
        description="Registration of every camera onto the master",
    )
    radiometry: RadiometryParams = field(
        default_factory=RadiometryParams,
        description="Digital numbers to reflectance (BRF)",
    )
    organs: OrganParams = field(
        default_factory=OrganParams,
        description="Organ masks: soil / leaf / ear, sunny leaves, damage",
    )
    traits: TraitParams = field(default_factory=TraitParams, description="Per-organ traits")
    analysis: AnalysisParams = field(
        default_factory=AnalysisParams,
        description="Campaign analysis: thermal time, nitrogen, season dynamics, models, tests",
    )
    study: StudyParams = field(
        default_factory=StudyParams,
        description="Investigation and study description for MIAPPE / BrAPI exports",
    )

    _source: Path | None = PrivateAttr(None)

    @classmethod
    def load(cls, path: str | Path) -> CampaignConfig:
        """Read and validate ``campaign.toml`` (raises on the first problem; use
        :func:`phenofuse.validate.validate_campaign` to list them all)."""
        path = Path(path)
        with path.open("rb") as f:
            cfg = cls.model_validate(tomllib.load(f))
        cfg._source = path.resolve()
        return cfg

    @property
    def root(self) -> Path:
        """Folder of campaign.toml: relative paths are relative to it."""
        return self._source.parent if self._source is not None else Path.cwd()

    def resolve(self, relative: str | None) -> Path | None:
        """Absolute path of a path given in the configuration."""
        if relative is None or relative == "":
            return None
        p = Path(relative).expanduser()
        return p if p.is_absolute() else (self.root / p).resolve()

    @property
    def output_dir(self) -> Path:
        """Absolute output folder."""
        return self.resolve(self.paths.output)

    def section(self, name: str) -> BaseModel:
        """The parameter model of one configuration table (what a stage receives)."""
        return getattr(self, name)


def config_hash(cfg: CampaignConfig) -> str:
    """Hash of the effective configuration (defaults included): the runs table's
    ``config_hash`` and the exports' provenance."""
    blob = json.dumps(cfg.model_dump(mode="json"), sort_keys=True).encode()
    return hashlib.blake2b(blob, digest_size=8).hexdigest()


def iter_fields(model: type[BaseModel], prefix: str = ""):
    """Yield ``(key, default, unit, description)`` for every field of a model, recursively.

    Used by ``phenofuse config defaults``.
    """
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        annotation = info.annotation
        sub = model_of(annotation)
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        unit = extra.get("unit", "")
        if sub is not None and not _is_mapping(annotation):
            yield key, "", unit, info.description or ""
            yield from iter_fields(sub, prefix=key + ".")
        elif sub is not None:  # dict[str, Model]
            yield key, "{}", unit, info.description or ""
            yield from iter_fields(sub, prefix=key + ".<name>.")
        else:
            if info.default_factory is not None:
                default = info.default_factory()
            elif info.is_required():
                default = "(required)"
            else:
                default = info.default
            yield key, default, unit, info.description or ""


def model_of(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside a type annotation (``Model | None``, ``dict[str, Model]``)."""
    import typing

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        sub = model_of(arg)
        if sub is not None:
            return sub
    return None


def _is_mapping(annotation: Any) -> bool:
    import typing

    return typing.get_origin(annotation) is dict
