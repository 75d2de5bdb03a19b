"""The capture data model: one platform stop over a micro-plot, and the campaign of them.

A :class:`Capture` knows which sensors it has, loads their images lazily at native bit depth,
carries the exposure times, the incident-light spectrum, the plot, the time and the site (so
it can give the sun position).  A :class:`Campaign` is the manifest + the plots + the optional
weather and reference tables.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile

from phenofuse.config import CameraConfig, CampaignConfig, RigConfig, SiteConfig, path_problem
from phenofuse.io.images import InputError, read_image
from phenofuse.io.spectra import Spectrum, SpectrumError, read_ils_spectrum
from phenofuse.io.tables import GAIN_PREFIX, parse_float, parse_gain, parse_time, read_table
from phenofuse.meteo import sun_position

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class SunPosition:
    """Sun position at a capture (degrees; zenith is the apparent, refraction-corrected one)."""

    zenith_deg: float
    azimuth_deg: float

    @property
    def elevation_deg(self) -> float:
        """Apparent elevation above the horizon (deg)."""
        return 90.0 - self.zenith_deg


@dataclass
class Capture:
    """One capture of the manifest.

    Attributes
    ----------
    capture_id, plot_id : str
        Identifiers (``plot_id`` is empty for panel captures).
    time : datetime
        Time zone aware acquisition time.
    kind : str
        ``"canopy"`` or ``"panel"``.
    images : dict
        Sensor name -> image path, for the sensors present.
    exposures : dict
        Sensor name -> exposure time (s) where given.
    gains : dict
        Sensor name -> sensor gain (dimensionless, ``gain_<sensor>``) where given; the others
        are 1 (:meth:`gain`).
    ils_path : Path or None
        Incident-light spectrum CSV.
    site : SiteConfig or None
        Where the trial is (for the sun position).
    cameras : dict
        Sensor name -> camera description (size, bit depth) from rig.toml.
    line : int
        Line of ``captures.csv`` (for messages).
    """

    capture_id: str
    plot_id: str
    time: datetime
    kind: str
    images: dict[str, Path]
    exposures: dict[str, float] = field(default_factory=dict)
    ils_path: Path | None = None
    site: SiteConfig | None = None
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    line: int = 0
    gains: dict[str, float] = field(default_factory=dict)
    _loaded: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_loaded"] = {}  # never ship pixels between processes
        state.pop("sun", None)
        return state

    @property
    def sensors(self) -> frozenset[str]:
        """Names of the sensors this capture has an image for."""
        return frozenset(self.images)

    def has(self, *sensors: str) -> bool:
        """True when the capture has an image for every named sensor."""
        return all(s in self.images for s in sensors)

    def image(self, sensor: str) -> np.ndarray:
        """The sensor's raw image at native bit depth (read once, then kept).

        Raises
        ------
        InputError
            ``absent:<sensor>`` when the capture has no such sensor, ``missing:`` /
            ``unreadable:`` for file problems, ``size_mismatch:<sensor>`` when the image size
            differs from rig.toml.
        """
        if sensor in self._loaded:
            return self._loaded[sensor]
        if sensor not in self.images:
            raise InputError(f"absent:{sensor}", f"capture {self.capture_id} has no {sensor} image")
        arr = read_image(self.images[sensor], sensor)
        cam = self.cameras.get(sensor)
        if cam is not None:
            expected = (cam.height, cam.width)
            if arr.shape[:2] != expected:
                raise InputError(
                    f"size_mismatch:{sensor}",
                    f"{self.images[sensor]}: image is {arr.shape[1]} x {arr.shape[0]} px but "
                    f"rig.toml says {cam.width} x {cam.height} for {sensor}",
                )
            if cam.kind == "rgb" and (arr.ndim != 3 or arr.shape[2] < 3):
                raise InputError(
                    f"not_rgb:{sensor}", f"{self.images[sensor]}: expected an H x W x 3 RGB image"
                )
        self._loaded[sensor] = arr
        return arr

    def exposure(self, sensor: str) -> float:
        """Exposure time of a sensor (s).

        Raises
        ------
        InputError
            ``no_exposure:<sensor>`` when the manifest gives none.
        """
        if sensor not in self.exposures:
            raise InputError(
                f"no_exposure:{sensor}",
                f"captures.csv line {self.line}: exposure_{sensor} is empty (seconds expected)",
            )
        return self.exposures[sensor]

    def gain(self, sensor: str) -> float:
        """Sensor gain of this capture (dimensionless; 1 when ``gain_<sensor>`` is absent or
        empty): the DN are divided by it before the response curve
        (docs/methods/radiometry.md#camera-model)."""
        return self.gains.get(sensor, 1.0)

    def black_level(self, sensor: str) -> float:
        """Black level recorded in the sensor image's own metadata (DN): the mean of its TIFF
        ``BlackLevel`` tag (50714, DNG; MicaSense writes one value per Bayer cell).

        Raises
        ------
        InputError
            ``absent:<sensor>``; ``no_black_level:<sensor>`` when the image has no such tag
            (rig.toml says ``black_level = "metadata"``).
        """
        if sensor not in self.images:
            raise InputError(f"absent:{sensor}", f"capture {self.capture_id} has no {sensor} image")
        path = self.images[sensor]
        value = read_black_level(path)
        if value is None:
            raise InputError(
                f"no_black_level:{sensor}",
                f'{path}: no BlackLevel tag, but rig.toml says black_level = "metadata" for '
                f"{sensor}",
            )
        return value

    def ils(self) -> Spectrum:
        """Incident-light spectrum (wavelength in nm, irradiance in W m-2 nm-1).

        Raises
        ------
        InputError
            ``no_ils`` when the capture has no (readable) ILS record.
        """
        if self.ils_path is None:
            raise InputError("no_ils", f"capture {self.capture_id} has no ILS spectrum")
        try:
            return read_ils_spectrum(self.ils_path)
        except SpectrumError as exc:
            raise InputError("no_ils", f"unreadable ILS spectrum: {exc}") from exc

    @cached_property
    def sun(self) -> SunPosition:
        """Sun position at the site and time (pvlib's NREL SPA)."""
        if self.site is None:
            raise InputError("no_site", "the capture has no site: sun position unknown")
        zenith, azimuth = sun_position(
            self.time, self.site.latitude, self.site.longitude, self.site.elevation_m
        )
        return SunPosition(zenith, azimuth)


def read_black_level(path: str | Path) -> float | None:
    """Mean of the TIFF ``BlackLevel`` tag (50714) of an image's first page (DN), or None
    when the file has no such tag or is not a readable TIFF."""
    try:
        with tifffile.TiffFile(path) as tif:
            tag = tif.pages[0].tags.get(50714)
            if tag is None:
                return None
            value = np.asarray(tag.value, dtype=np.float64).ravel()
    except (OSError, ValueError, tifffile.TiffFileError):
        return None
    return float(value.mean()) if value.size else None


@dataclass(frozen=True)
class ManifestIssue:
    """A problem with one manifest row found while loading the campaign."""

    line: int
    capture_id: str
    column: str
    reason: str
    message: str
    fatal_for_row: bool


@dataclass
class Campaign:
    """A campaign: configuration, rig, captures and tables.

    Build it with :func:`load_campaign`.
    """

    config: CampaignConfig
    rig: RigConfig
    captures: list[Capture]
    plots: pd.DataFrame
    weather: pd.DataFrame | None = None
    references: pd.DataFrame | None = None
    issues: list[ManifestIssue] = field(default_factory=list)

    def capture(self, capture_id: str) -> Capture:
        """The capture with that id."""
        for c in self.captures:
            if c.capture_id == capture_id:
                return c
        raise KeyError(capture_id)

    def row_qc(self) -> dict[str, list[ManifestIssue]]:
        """Manifest issues by capture id (rows that were kept)."""
        out: dict[str, list[ManifestIssue]] = {}
        for issue in self.issues:
            out.setdefault(issue.capture_id, []).append(issue)
        return out


def parse_manifest(
    df: pd.DataFrame,
    rig: RigConfig,
    base: Path,
    site: SiteConfig | None,
    plot_ids: set[str] | None = None,
    file_label: str = "captures.csv",
) -> tuple[list[Capture], list[ManifestIssue]]:
    """Turn manifest rows into captures, collecting every row problem.

    Rows without a usable ``capture_id``, ``time`` or ``kind`` are dropped (their issue has
    ``fatal_for_row=True``); other problems keep the row and flag it (an image or ILS cell that
    is not a usable path, :func:`phenofuse.config.path_problem`, is left out).
    """
    captures: list[Capture] = []
    issues: list[ManifestIssue] = []
    seen: dict[str, int] = {}
    sensors = [s for s in rig.cameras if s in df.columns]
    for idx, row in df.iterrows():
        line = int(idx) + 2
        cid = row.get("capture_id", "")

        def issue(column: str, reason: str, message: str, fatal: bool, cid=cid, line=line):
            issues.append(
                ManifestIssue(
                    line,
                    cid or f"line{line}",
                    column,
                    reason,
                    f"{file_label} line {line}, column {column!r}: {message}",
                    fatal,
                )
            )

        if all(str(v) == "" for v in row.to_numpy()):
            issue("*", "manifest:empty_row", "empty row (every cell is empty); skipped", True)
            continue
        if not cid:
            issue("capture_id", "manifest:capture_id", "capture_id is empty; row skipped", True)
            continue
        if not _ID_RE.match(cid):
            issue(
                "capture_id",
                "manifest:capture_id",
                f"capture_id {cid!r} may only use letters, digits, '.', '_' and '-' (it names "
                "the output folder); row skipped",
                True,
            )
            continue
        if cid in seen:
            issue(
                "capture_id",
                "manifest:duplicate_id",
                f"capture_id {cid!r} already used on line {seen[cid]}; row skipped",
                True,
            )
            continue
        seen[cid] = line
        try:
            t = parse_time(row.get("time", ""))
        except ValueError as exc:
            issue("time", "manifest:time", f"{exc}; row skipped", True)
            continue
        kind = row.get("kind", "") or "canopy"
        if kind not in ("canopy", "panel"):
            issue(
                "kind",
                "manifest:kind",
                f"kind {kind!r} must be 'canopy' or 'panel'; row skipped",
                True,
            )
            continue
        plot = row.get("plot_id", "")
        if kind == "canopy" and not plot:
            issue("plot_id", "manifest:plot_id", "plot_id is empty for a canopy capture", False)
        elif plot and plot_ids is not None and plot not in plot_ids:
            issue("plot_id", "manifest:plot_id", f"plot_id {plot!r} is not in plots.csv", False)
        images: dict[str, Path] = {}
        exposures: dict[str, float] = {}
        for s in sensors:
            cell = row.get(s, "")
            unusable = path_problem(cell) if cell else None
            if unusable:
                issue(s, f"manifest:path:{s}", f"not a usable path: {unusable}; no image", False)
            elif cell:
                p = Path(cell).expanduser()
                images[s] = p if p.is_absolute() else (base / p)
            ecol = f"exposure_{s}"
            if ecol in df.columns and row.get(ecol, ""):
                try:
                    e = float(row[ecol])
                except ValueError:
                    issue(
                        ecol,
                        f"manifest:exposure:{s}",
                        f"{row[ecol]!r} is not a number (exposure in seconds)",
                        False,
                    )
                    continue
                if not e > 0:
                    issue(ecol, f"manifest:exposure:{s}", f"exposure {e} s must be > 0", False)
                elif e > 10:
                    issue(
                        ecol,
                        f"manifest:exposure_units:{s}",
                        f"exposure {e:g} s is implausible: exposure times are in seconds "
                        "(milliseconds given?)",
                        False,
                    )
                else:
                    exposures[s] = e
        gains: dict[str, float] = {}
        for s in sensors:
            gcol = f"{GAIN_PREFIX}{s}"
            if gcol in df.columns and row.get(gcol, ""):
                try:
                    gains[s] = parse_gain(row[gcol])
                except ValueError as exc:
                    issue(gcol, f"manifest:gain:{s}", f"{exc}; gain 1 used", False)
        ils_cell = row.get("ils", "")
        ils = None
        unusable = path_problem(ils_cell) if ils_cell else None
        if unusable:
            issue("ils", "manifest:ils", f"not a usable path: {unusable}; no ILS record", False)
        elif ils_cell:
            p = Path(ils_cell).expanduser()
            ils = p if p.is_absolute() else base / p
        captures.append(
            Capture(
                cid, plot, t, kind, images, exposures, ils, site, dict(rig.cameras), line, gains
            )
        )
    return captures, issues


def load_campaign(config: CampaignConfig, rig: RigConfig | None = None) -> Campaign:
    """Load the manifest and tables of a validated configuration.

    Parameters
    ----------
    config
        The campaign configuration (its folder resolves relative paths).
    rig
        The rig; read from ``paths.rig`` when omitted.

    Raises
    ------
    TableError
        When ``captures.csv`` or ``plots.csv`` cannot be read at all.
    """
    if rig is None:
        rig = RigConfig.load(config.resolve(config.paths.rig))
    plots = read_table(config.resolve(config.paths.plots))
    manifest_path = config.resolve(config.paths.captures)
    manifest = read_table(manifest_path)
    captures, issues = parse_manifest(
        manifest,
        rig,
        config.root,
        config.site,
        set(plots["plot_id"]) if "plot_id" in plots else None,
        manifest_path.name,
    )
    weather = references = None
    if config.paths.weather:
        weather = read_table(config.resolve(config.paths.weather))
    if config.paths.references:
        references = read_table(config.resolve(config.paths.references))
    return Campaign(config, rig, captures, plots, weather, references, issues)


__all__ = [
    "Campaign",
    "Capture",
    "InputError",
    "ManifestIssue",
    "SunPosition",
    "load_campaign",
    "parse_float",
    "parse_manifest",
]
