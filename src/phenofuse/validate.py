"""Validation of a whole campaign folder, reporting every problem at once.

Each :class:`Problem` names the file, the key or CSV line/column, what was expected and, where
one is known, the fix.  ``phenofuse validate campaign.toml`` prints them and exits with code 2
when any is an error.

Every file is checked as far as it can be: a table of ``campaign.toml`` or ``rig.toml`` with an
error is reported and left out, and the rest (the other cameras, the manifest, the images) is
still checked against what did parse.  A problem whose ``where`` starts with ``"line "``
concerns one CSV row (the run flags that capture and goes on); the others are
configuration-level (an error among them stops ``phenofuse run``).
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import re
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ValidationError

from phenofuse.capture import parse_manifest
from phenofuse.config import (
    SENSOR_NAME_PATTERN,
    CameraConfig,
    CampaignConfig,
    PanelConfig,
    PlantMaskParams,
    RigConfig,
    StereoPairConfig,
    model_of,
    path_problem,
)
from phenofuse.io.images import (
    IMAGE_SUFFIXES,
    ImageSummary,
    image_shape,
    image_summary,
    nonlinear_message,
)
from phenofuse.io.spectra import SpectrumError, read_filter_curve, read_ils_spectrum
from phenofuse.io.tables import (
    CAPTURE_COLUMNS,
    CAPTURE_OPTIONAL,
    GAIN_PREFIX,
    PLOT_COLUMNS,
    PLOT_OPTIONAL,
    REFERENCE_COLUMNS,
    WEATHER_COLUMNS,
    TableError,
    parse_gain,
    parse_time,
    read_table,
)

#: Images whose pixels are read per sensor for the plausibility checks (spread evenly over
#: the manifest), and at most in all: validation stays fast (it runs before every run).
IMAGES_PER_SENSOR = 3
MAX_IMAGE_READS = 24
#: ILS records read (spread over the manifest) for their wavelength range.
ILS_SAMPLES = 5
#: Longest plausible exposure of an RGB or multispectral camera in the field (s).
MAX_EXPOSURE_S = {"rgb": 1.0, "mono": 1.0}
#: The run ignores exposures above this (``phenofuse.capture.parse_manifest``).
RUN_MAX_EXPOSURE_S = 10.0
#: Plausible temperatures of a canopy or panel in a thermal image (°C).
THERMAL_RANGE_C = (-40.0, 80.0)
#: Usual sensor bit depths, the first that holds the data is suggested.
_BIT_DEPTHS = (8, 10, 12, 14, 16)
#: Required tables of campaign.toml replaced by placeholders while the rest is checked.
_CAMPAIGN_PLACEHOLDERS = {"campaign": {"name": "?"}, "site": {"latitude": 0.0, "longitude": 0.0}}


@dataclass(frozen=True)
class Problem:
    """One problem of a campaign.

    Attributes
    ----------
    severity : str
        ``"error"`` (the run cannot use this), ``"warning"`` or ``"info"`` (for another
        command than ``run``, e.g. the MIAPPE fields an export needs).
    file : str
        The file concerned.
    where : str
        Key (``site.latitude``) or location (``line 4, column 'ms800'``), or ``""``.
    message : str
        What is wrong and what was expected.
    fix : str
        What to do about it, or ``""``.
    from_data : bool
        Found in the images (bit depth against their values, thermal units...), not in the
        configuration itself: ``phenofuse run`` flags the captures and goes on instead of
        stopping.
    """

    severity: str
    file: str
    where: str
    message: str
    fix: str = ""
    from_data: bool = False

    def __str__(self) -> str:
        loc = f" [{self.where}]" if self.where else ""
        text = f"{self.severity}: {self.file}{loc}: {self.message}"
        return f"{text}; fix: {self.fix}" if self.fix else text


@dataclass
class ValidationReport:
    """All problems of a campaign (errors first when printed)."""

    problems: list[Problem]

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors


def _key(loc: tuple) -> str:
    return ".".join(str(x) for x in loc)


def _load_toml(path: Path, problems: list[Problem]) -> dict | None:
    if not path.is_file():
        problems.append(Problem("error", str(path), "", "file not found"))
        return None
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        problems.append(Problem("error", str(path), "", f"invalid TOML: {exc}"))
    except UnicodeDecodeError as exc:
        problems.append(Problem("error", str(path), "", f"not UTF-8 text: {exc}"))
    return None


# --------------------------------------------------------------------------------------
# TOML files: schema errors, unknown keys, and the valid rest of a file with errors
# --------------------------------------------------------------------------------------


def _validated(
    cls: type[BaseModel], data: dict, path: Path, problems: list[Problem]
) -> tuple[BaseModel | None, list[dict]]:
    """The model of ``data`` (None on errors, each reported) and pydantic's error list;
    unknown keys are reported either way."""
    obj, errors = None, []
    try:
        obj = cls.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        for err in errors:
            where = _key(err["loc"])
            msg = err["msg"].removeprefix("Value error, ")
            got = err.get("input")
            if err["type"] == "missing":
                msg = "required key is missing"
            elif not isinstance(got, dict):
                msg = f"{msg} (got {got!r})"
            problems.append(Problem("error", str(path), where, msg))
    _unknown_keys(cls, data, path, problems, ())
    return obj, errors


#: Keys phenofuse no longer reads: (message, fix) instead of a plain "unknown key".
RETIRED_KEYS: dict[str, tuple[str, str]] = {
    "stereo.calibration": (
        "not read: 'phenofuse calibrate stereo' writes the pair's calibration (intrinsics, "
        "distortion, pose) into the [cameras.NAME] tables of rig.toml itself",
        "remove the key; run 'phenofuse calibrate stereo --rig rig.toml ...' to calibrate",
    ),
}


def _unknown_keys(
    cls: type[BaseModel], data: dict, path: Path, problems: list[Problem], prefix: tuple
) -> None:
    """Warn about keys the models do not know (typos), with a suggestion.

    Works on the TOML data, not on a validated model, so that a file with errors still gets
    its typos reported.
    """
    fields = cls.model_fields
    for key, value in data.items():
        info = fields.get(key)
        if info is None:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            retired = RETIRED_KEYS.get(_key(prefix + (key,)))
            if retired:
                msg, fix = retired
            elif close:
                msg, fix = f"unknown key; did you mean {close[0]!r}?", f"rename it to {close[0]!r}"
            else:
                msg, fix = "unknown key (kept, not used by phenofuse)", ""
            problems.append(Problem("warning", str(path), _key(prefix + (key,)), msg, fix))
            continue
        sub = model_of(info.annotation)
        if sub is None or not isinstance(value, dict):
            continue
        if typing.get_origin(info.annotation) is dict:  # [cameras.NAME], [targets.NAME]
            for name, table in value.items():
                if isinstance(table, dict):
                    _unknown_keys(sub, table, path, problems, prefix + (key, name))
        else:
            _unknown_keys(sub, value, path, problems, prefix + (key,))


def _salvage(
    cls: type[BaseModel],
    data: dict,
    placeholders: dict | None = None,
    model_level: tuple[str, ...] = (),
) -> BaseModel | None:
    """The model of the valid part of ``data``: the keys with errors are dropped (their
    default applies; a required table gets its placeholder), so the rest can be checked.

    ``model_level`` are the keys dropped for an error of the whole model (a cross-key rule).
    Errors met here are not reported (:func:`_validated` reported the file's own).
    """
    placeholders = placeholders or {}
    data = copy.deepcopy(data)
    for _ in range(32):
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            errors = exc.errors()
        changed = False
        for err in errors:
            loc = tuple(err["loc"])
            if err["type"] == "missing":
                if len(loc) == 1:
                    if loc[0] not in placeholders:
                        return None
                    data[loc[0]] = copy.deepcopy(placeholders[loc[0]])
                    changed = True
                    continue
                loc = loc[:-1]  # a required key is missing: drop its table
            if not loc:
                for key in model_level:
                    changed |= data.pop(key, None) is not None
                continue
            changed |= _drop(data, loc)
        if not changed:
            return None
    return None


def _drop(data: dict, loc: tuple) -> bool:
    """Remove the key at ``loc`` (a position inside a list removes the list); False when it
    is gone already (an earlier error removed it or a table above it)."""
    node, parent, last = data, None, None
    for key in loc:
        if not isinstance(node, dict):
            break  # inside a list or a value: drop the key that holds it
        if key not in node:
            return False
        parent, last, node = node, key, node[key]
    if parent is None:
        return False
    del parent[last]
    return True


def _load_rig(
    data: dict, path: Path, problems: list[Problem]
) -> tuple[RigConfig, dict[str, str | None]]:
    """The rig of ``rig.toml`` and its unverified cameras.

    With errors, every ``[cameras.NAME]`` table is kept or left out on its own: the returned
    rig holds the valid cameras (and the other valid tables); the cameras left out are
    returned as ``{name: kind or None}``, so that their manifest columns are still checked as
    far as possible (the files exist) and not taken for unknown columns.
    """
    rig, errors = _validated(RigConfig, data, path, problems)
    if rig is not None:
        return rig, {}
    raw = data.get("cameras") if isinstance(data.get("cameras"), dict) else {}
    named = {n: t for n, t in raw.items() if re.match(SENSOR_NAME_PATTERN, str(n))}
    rig = _salvage(RigConfig, {**data, "cameras": named}, model_level=("stereo",))
    if rig is None:
        rig = RigConfig.model_construct(cameras={}, stereo=None)
    stereo = data.get("stereo")
    if isinstance(stereo, dict) and not any(not e["loc"] for e in errors):
        # The stereo rule of RigConfig only runs once every camera is valid: apply it here.
        for side in ("left", "right"):
            name = stereo.get(side, StereoPairConfig.model_fields[side].default)
            if isinstance(name, str) and name not in raw:
                problems.append(
                    Problem(
                        "error",
                        str(path),
                        f"stereo.{side}",
                        f"stereo.{side} = {name!r} is not a camera of the rig "
                        f"(cameras: {', '.join(map(str, raw)) or 'none'})",
                    )
                )
    unverified = {}
    for name, table in raw.items():
        if name not in rig.cameras:
            kind = table.get("kind") if isinstance(table, dict) else None
            unverified[str(name)] = kind if isinstance(kind, str) else None
    return rig, unverified


def _check_indices(cfg: CampaignConfig, path: Path, problems: list[Problem]) -> None:
    """``[traits] indices`` must name indices of the registry (the run looks each up)."""
    from phenofuse.traits.indices import INDICES

    names = list(INDICES)
    for name in cfg.traits.indices:
        if name in INDICES:
            continue
        close = difflib.get_close_matches(str(name).lower(), names, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        problems.append(
            Problem(
                "error",
                str(path),
                "traits.indices",
                f"unknown index {name!r} (available: {', '.join(names)}){hint}",
                f"keep only {', '.join(names)} in [traits] indices",
            )
        )


_ORGAN_BAND_FIELDS = (
    "nir_band_nm",
    "rescue_band_nm",
    "blue_band_nm",
    "sunlit_band_nm",
    "red_band_nm",
)


def _check_bands(cfg: CampaignConfig, rig: RigConfig, path: Path, problems: list[Problem]) -> None:
    """Band overrides must name bands of the rig; indices and the organ masks' threshold
    should find the bands of their spectral roles (docs/methods/traits.md#spectral-roles)."""
    from phenofuse.params.traits import format_bands, resolve_band
    from phenofuse.traits.indices import INDICES, nearest_band, resolve_index

    band_nm = [float(rig.cameras[n].band_nm) for n in rig.bands()]
    have = format_bands(band_nm)
    for role, nm in cfg.traits.bands.items():
        if not resolve_band(role, band_nm, nm).found:
            problems.append(
                Problem(
                    "error",
                    str(path),
                    f"traits.bands.{role}",
                    f"[traits] bands.{role} = {nm:g} nm: no band of the rig within 15 nm "
                    f"(the rig's bands: {have})",
                    "set it to the centre of one of the rig's bands, or remove it",
                )
            )
    for name in cfg.traits.indices:
        if name not in INDICES or not band_nm:
            continue  # _check_indices reports unknown names; no band, no index
        b = resolve_index(INDICES[name], band_nm, cfg.traits.bands)
        if not b.available and not any(c.override_key for c in b.missing):
            problems.append(
                Problem(
                    "warning",
                    str(path),
                    "traits.indices",
                    b.unavailable_message().replace("this capture's", "the rig's"),
                    b.unavailable_fix(),
                )
            )
    tol = cfg.organs.band_tolerance_nm
    for key in _ORGAN_BAND_FIELDS:
        nm = getattr(cfg.organs, key)
        if nm is not None and band_nm and nearest_band(band_nm, nm, tol) is None:
            problems.append(
                Problem(
                    "error",
                    str(path),
                    f"organs.{key}",
                    f"[organs] {key} = {nm:g} nm: no band of the rig within {tol:g} nm "
                    f"(the rig's bands: {have})",
                    "set it to the centre of one of the rig's bands, or remove it (None: the "
                    "band of the rule's spectral role)",
                )
            )


def _check_rig(
    rig: RigConfig,
    unverified: dict[str, str | None],
    rig_path: Path,
    problems: list[Problem],
    plant: PlantMaskParams | None = None,
) -> None:
    mono = [n for n, c in rig.cameras.items() if c.kind == "mono"]
    if rig.master not in rig.cameras and rig.master not in unverified and mono:
        # an RGB-only (or RGB + thermal) rig has no master by design: its reference is RGB
        problems.append(
            Problem(
                "warning",
                str(rig_path),
                "master",
                f"master camera {rig.master!r} is not among the cameras; the reference "
                f"frame will be {rig.reference!r} and the bands ({', '.join(mono)}) get no "
                "registration, BRF or indices",
                f"set master to one of {', '.join(mono)} (the near-infrared band, usually)",
            )
        )
    for key, command in (("ddtm", "ddtm"), ("response", "response")):
        value = getattr(rig, key)
        if value:
            f = Path(value).expanduser()
            f = f if f.is_absolute() else rig_path.parent / f
            if not f.is_file():
                problems.append(
                    Problem(
                        "error",
                        str(rig_path),
                        key,
                        f"{f} does not exist",
                        f"correct the path (relative to rig.toml), remove the key, or write "
                        f"the file with 'phenofuse calibrate {command}'",
                    )
                )
    for name, cam in rig.cameras.items():
        _check_field_of_view(name, cam, rig_path, problems)
        if cam.kind == "rgb" and cam.channel_gains is None:
            problems.append(
                Problem(
                    "warning",
                    str(rig_path),
                    f"cameras.{name}.channel_gains",
                    f"not set: {(plant or PlantMaskParams()).rgb_rule(False)}; on raw digital "
                    "numbers the green threshold fails once the canopy closes; measure them "
                    "from a grey card with "
                    "`phenofuse calibrate white-balance` (docs/data-format.md)",
                )
            )
        _check_camera_model(name, cam, rig_path, problems)
        if cam.filter_curve:
            fc = rig_path.parent / cam.filter_curve
            if not fc.is_file():
                problems.append(
                    Problem(
                        "error",
                        str(rig_path),
                        f"cameras.{name}.filter_curve",
                        f"{fc} does not exist",
                    )
                )


def _columns(df, required, path: Path, problems: list[Problem], what: str) -> bool:
    missing = [c for c in required if c not in df.columns]
    if missing:
        problems.append(
            Problem(
                "error",
                str(path),
                "header",
                f"missing column(s) {', '.join(missing)}; a {what} needs {', '.join(required)}",
            )
        )
    return not missing


# --------------------------------------------------------------------------------------
# The campaign
# --------------------------------------------------------------------------------------


def validate_campaign(path: str | Path, check_images: bool = True) -> ValidationReport:
    """Check a campaign completely and return every problem found.

    Checks: TOML syntax and schema of ``campaign.toml`` / ``rig.toml`` / ``panel.toml``
    (each camera on its own), unknown keys, ``[traits] indices``; that every path exists;
    manifest columns against the rig's sensors; every row (ids, duplicates, times with
    offsets, kinds, plots, exposures and their units, image files, image sizes against the
    rig); a sample of the images' pixels (bit depth against the values, thermal images in
    °C, band centres in the metadata); the plots, weather and references tables.

    Parameters
    ----------
    path
        ``campaign.toml``.
    check_images
        Read the image headers (sizes against ``rig.toml``) and the pixels of a few images
        per sensor (at most :data:`MAX_IMAGE_READS`); False reads no image.
    """
    problems: list[Problem] = []
    path = Path(path).resolve()
    data = _load_toml(path, problems)
    if data is None:
        return ValidationReport(problems)
    cfg, _ = _validated(CampaignConfig, data, path, problems)
    if cfg is None:
        # Keep going with what is valid, so that every problem is reported at once.
        cfg = _salvage(CampaignConfig, data, _CAMPAIGN_PLACEHOLDERS)
        if cfg is None:
            return ValidationReport(problems)
    cfg._source = path
    _check_indices(cfg, path, problems)

    def resolved(key: str, value: str | None) -> Path | None:
        p = cfg.resolve(value)
        if p is None:
            return None
        if not p.exists():
            problems.append(
                Problem(
                    "error",
                    str(path),
                    f"paths.{key}",
                    f"{p} does not exist (paths are relative to {path.name})",
                )
            )
            return None
        return p

    rig_path = resolved("rig", cfg.paths.rig)
    rig, unverified = None, None
    if rig_path is not None:
        rig_data = _load_toml(rig_path, problems)
        if rig_data is not None:
            rig, unverified = _load_rig(rig_data, rig_path, problems)
            _check_rig(rig, unverified, rig_path, problems, cfg.plant)
            _check_bands(cfg, rig, path, problems)
    panel_path = resolved("panel", cfg.paths.panel)
    if panel_path is not None:
        pdata = _load_toml(panel_path, problems)
        if pdata is not None:
            _validated(PanelConfig, pdata, panel_path, problems)

    plot_ids: set[str] | None = None
    plots_path = resolved("plots", cfg.paths.plots)
    if plots_path is not None:
        try:
            plots = read_table(plots_path)
        except TableError as exc:
            problems.append(Problem("error", str(plots_path), "", str(exc)))
        else:
            if _columns(plots, PLOT_COLUMNS, plots_path, problems, "plot table"):
                plot_ids = set(plots["plot_id"])
                dup = plots["plot_id"][plots["plot_id"].duplicated()]
                for i, pid in dup.items():
                    problems.append(
                        Problem(
                            "error", str(plots_path), f"line {i + 2}", f"duplicate plot_id {pid!r}"
                        )
                    )
                for i, pid in plots["plot_id"].items():
                    if not pid:
                        problems.append(
                            Problem("error", str(plots_path), f"line {i + 2}", "plot_id is empty")
                        )
            for col in PLOT_OPTIONAL:
                if col not in plots.columns:
                    problems.append(
                        Problem(
                            "warning",
                            str(plots_path),
                            "header",
                            f"no {col!r} column (needed for thermal time / reports)",
                        )
                    )
            if "plot_id" in plots.columns:
                _check_study(cfg, plots, path, plots_path, problems)
            if "sowing_date" in plots.columns:
                for i, v in plots["sowing_date"].items():
                    try:
                        _parse_date(v)
                    except ValueError:
                        problems.append(
                            Problem(
                                "error",
                                str(plots_path),
                                f"line {i + 2}, column 'sowing_date'",
                                f"{v!r} is not a date (expected YYYY-MM-DD)",
                            )
                        )

    cap_path = resolved("captures", cfg.paths.captures)
    if cap_path is not None:
        try:
            manifest = read_table(cap_path)
        except TableError as exc:
            problems.append(Problem("error", str(cap_path), "", str(exc)))
        else:
            _validate_manifest(
                manifest, cfg, rig, unverified, rig_path, cap_path, plot_ids, problems, check_images
            )

    for key, required, what in (
        ("weather", WEATHER_COLUMNS, "weather table"),
        ("references", REFERENCE_COLUMNS, "reference table"),
    ):
        p = resolved(key, getattr(cfg.paths, key))
        if p is None:
            continue
        try:
            df = read_table(p)
        except TableError as exc:
            problems.append(Problem("error", str(p), "", str(exc)))
            continue
        if not _columns(df, required, p, problems, what):
            continue
        if key == "weather":
            _validate_weather(df, p, problems)
        else:
            _validate_references(df, p, plot_ids, problems)
    return ValidationReport(problems)


def _check_study(cfg: CampaignConfig, plots, path: Path, plots_path: Path, problems) -> None:
    """``[study]``: the mandatory MIAPPE fields still missing (one ``info`` line: exports
    need them, a run does not), factor columns and event plots that plots.csv lacks."""
    for col in cfg.study.factors:
        if col not in plots.columns:
            problems.append(Problem(
                "warning", str(path), f"study.factors.{col}",
                f"{col!r} is not a column of {plots_path.name}",
                fix=f"name one of: {', '.join(plots.columns)}",
            ))  # fmt: skip
    known = set(plots["plot_id"]) if "plot_id" in plots.columns else set()
    for i, event in enumerate(cfg.study.events):
        unknown = [p for p in event.plots if p not in known]
        if unknown:
            problems.append(Problem(
                "warning", str(path), f"study.events[{i}].plots",
                f"unknown plot(s) {', '.join(unknown)} (not in {plots_path.name})",
            ))  # fmt: skip
    missing = cfg.study.missing_fields()
    if missing:
        problems.append(Problem(
            "info", str(path), "study",
            f"{len(missing)} mandatory MIAPPE field(s) missing for 'phenofuse export': "
            + "; ".join(f"{f} ({k})" for f, k in missing),
            fix="set them in campaign.toml [study] (docs/export.md#study)",
        ))  # fmt: skip


def _parse_date(value: str):
    from datetime import date

    return date.fromisoformat(value)


# --------------------------------------------------------------------------------------
# The manifest
# --------------------------------------------------------------------------------------


def _validate_manifest(
    df,
    cfg: CampaignConfig,
    rig: RigConfig | None,
    unverified: dict[str, str | None] | None,
    rig_path: Path | None,
    cap_path: Path,
    plot_ids: set[str] | None,
    problems: list[Problem],
    check_images: bool,
) -> None:
    """Columns, rows, exposures and images of ``captures.csv``.

    ``rig`` holds the cameras that are fully described; ``unverified`` the cameras of
    ``rig.toml`` whose table has errors (``{name: kind or None}``): their image files are
    checked to exist, nothing more.  Without any rig (``rig.toml`` missing or not TOML), every
    column that is not a standard one is taken for an unverified camera.
    """
    f = str(cap_path)
    if not _columns(df, CAPTURE_COLUMNS, cap_path, problems, "capture manifest"):
        return
    standard = set(CAPTURE_COLUMNS) | set(CAPTURE_OPTIONAL)
    guessed = rig is None
    if rig is None:
        rig = RigConfig.model_construct(cameras={}, stereo=None)
        unverified = {
            c: None
            for c in df.columns
            if c not in standard and not c.startswith(("exposure_", GAIN_PREFIX))
        }
    unverified = unverified or {}
    kinds: dict[str, str | None] = {n: c.kind for n, c in rig.cameras.items()} | unverified
    known = standard | set(kinds) | {f"exposure_{s}" for s in kinds} | _gain_columns(kinds)
    cameras = ", ".join(kinds) or "none"
    for col in df.columns:
        if col in known:
            continue
        close = difflib.get_close_matches(col, sorted(known), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        fix = f"rename the column to {close[0]!r}" if close else ""
        if col.startswith("exposure_"):
            problems.append(
                Problem(
                    "error",
                    f,
                    f"column {col!r}",
                    f"exposure column for {col[9:]!r}, which is not a camera of "
                    f"rig.toml (cameras: {cameras}){hint}",
                    fix,
                )
            )
        elif df[col].str.lower().str.endswith(IMAGE_SUFFIXES).any():
            problems.append(
                Problem(
                    "error",
                    f,
                    f"column {col!r}",
                    f"holds image paths but {col!r} is not a camera of rig.toml "
                    f"(cameras: {cameras}){hint}",
                    fix,
                )
            )
        else:
            problems.append(
                Problem("warning", f, f"column {col!r}", f"unknown column, ignored{hint}", fix)
            )
    if not guessed:
        for s in kinds:
            if s not in df.columns:
                problems.append(
                    Problem(
                        "warning", f, "header", f"no column for rig camera {s!r}: no capture has it"
                    )
                )
    captures, issues = parse_manifest(df, rig, cfg.root, cfg.site, plot_ids, cap_path.name)
    for issue in issues:
        if issue.reason.startswith(("manifest:exposure", "manifest:gain")):
            continue  # checked below, for every camera kind
        fix = ""
        if issue.reason == "manifest:plot_id" and "not in plots.csv" in issue.message:
            fix = "add the plot to plots.csv or correct plot_id"
        elif issue.reason.startswith("manifest:path:") or issue.reason == "manifest:ils":
            fix = f"correct the path, relative to {cfg.root}, or leave the cell empty"
        problems.append(
            Problem(
                "error",
                f,
                f"line {issue.line}, column {issue.column!r}",
                issue.message.split(": ", 1)[1],
                fix,
            )
        )
    samples: dict[str, list[tuple[int, Path]]] = {s: [] for s in rig.cameras}
    for cap in captures:
        row = df.loc[cap.line - 2]
        images = dict(cap.images)
        for s in unverified:
            cell = row.get(s, "") if s in df.columns else ""
            unusable = path_problem(cell) if cell else None
            if unusable:
                problems.append(
                    Problem(
                        "error",
                        f,
                        f"line {cap.line}, column {s!r}",
                        f"not a usable path: {unusable}",
                        f"correct the path, relative to {cfg.root}, or leave the cell empty",
                    )
                )
            elif cell:
                p = Path(cell).expanduser()
                images[s] = p if p.is_absolute() else cfg.root / p
        for sensor, img in images.items():
            where = f"line {cap.line}, column {sensor!r}"
            if not img.is_file():
                problems.append(
                    Problem(
                        "error",
                        f,
                        where,
                        f"image {img} not found",
                        f"correct the path, relative to {cfg.root}, or leave the cell empty",
                    )
                )
                continue
            cam = rig.cameras.get(sensor)
            if cam is None or not check_images:
                continue
            try:
                shape = image_shape(img)
            except Exception as exc:
                problems.append(
                    Problem("error", f, where, f"{img} is not a readable TIFF, PNG or JPEG ({exc})")
                )
                continue
            if cam.kind == "rgb" and len(shape) == 3 and shape[0] == 3:
                shape = shape[1:] + shape[:1]
            if tuple(shape[:2]) != (cam.height, cam.width):
                problems.append(
                    Problem(
                        "error",
                        f,
                        where,
                        f"{img.name} is {shape[1]} x {shape[0]} px; rig.toml "
                        f"expects {cam.width} x {cam.height} for {sensor}",
                        f"check the image, or width and height in [cameras.{sensor}]",
                    )
                )
                continue
            samples[sensor].append((cap.line, img))
        for sensor, kind in kinds.items():
            _check_exposure(row, sensor, kind, sensor in images, df.columns, cap.line, f, problems)
            _check_gain(row, sensor, kind, df.columns, cap.line, f, problems)
        if cap.ils_path is not None and not cap.ils_path.is_file():
            problems.append(
                Problem(
                    "error",
                    f,
                    f"line {cap.line}, column 'ils'",
                    f"ILS spectrum {cap.ils_path} not found",
                )
            )
    if not captures:
        problems.append(Problem("error", f, "", "no usable capture in the manifest"))
    if rig_path is not None and not guessed:
        _check_ils_coverage(captures, rig, str(rig_path), f, problems)
    if check_images and rig_path is not None:
        _check_image_content(rig, samples, str(rig_path), cap_path.name, f, problems)


def _gain_columns(kinds: dict[str, str | None]) -> set[str]:
    """The ``gain_<sensor>`` manifest columns of the rig's cameras of raw DN (not thermal)."""
    return {f"{GAIN_PREFIX}{s}" for s, kind in kinds.items() if kind != "thermal"}


def _check_gain(row, sensor, kind, columns, line, f, problems) -> None:
    """Gain of one sensor in one row: empty (1) or a finite number > 0."""
    col = f"{GAIN_PREFIX}{sensor}"
    if col not in columns or kind == "thermal":
        return
    cell = row.get(col, "")
    try:
        parse_gain(cell)
    except ValueError as exc:
        problems.append(
            Problem(
                "error",
                f,
                f"line {line}, column {col!r}",
                f"{exc}; the run uses gain 1 for this image",
                "give the sensor gain relative to the calibration (MicaSense: ISO / 100), or "
                "leave the cell empty for 1",
            )
        )


#: Largest relative difference between a focal length and the one its stated field of view
#: gives (lens distortion makes them differ by a few per cent on real lenses).
FOV_TOLERANCE = 0.05


def _check_field_of_view(name: str, cam, rig_path: Path, problems: list[Problem]) -> None:
    """``fx`` / ``fy`` against ``hfov_deg`` / ``vfov_deg`` when a camera states both."""
    for f_key, fov_key, size in (("fx", "hfov_deg", cam.width), ("fy", "vfov_deg", cam.height)):
        f, fov = getattr(cam, f_key), getattr(cam, fov_key)
        if f is None or fov is None:
            continue
        from_fov = size / 2.0 / math.tan(math.radians(fov) / 2.0)
        if abs(f - from_fov) > FOV_TOLERANCE * from_fov:
            implied = math.degrees(2.0 * math.atan(size / 2.0 / f))
            problems.append(
                Problem(
                    "warning",
                    str(rig_path),
                    f"cameras.{name}.{f_key}",
                    f"{f_key} = {f:g} px gives a field of view of {implied:.1f} deg over "
                    f"{size} px, but {fov_key} = {fov:g} deg ({f_key} {from_fov:.0f} px): they "
                    f"differ by more than {FOV_TOLERANCE:.0%}",
                    f"check the intrinsics calibration of {name} (and its width/height) or "
                    f"correct {fov_key}; calibrated intrinsics take precedence",
                )
            )


def _check_camera_model(name: str, cam, rig_path: Path, problems: list[Problem]) -> None:
    """The files and the consistency of a camera's DN model (black level, flat field)."""
    if cam.flat_field:
        ff = Path(cam.flat_field).expanduser()
        ff = ff if ff.is_absolute() else rig_path.parent / ff
        where = f"cameras.{name}.flat_field"
        if not ff.is_file():
            problems.append(Problem("error", str(rig_path), where, f"{ff} does not exist"))
        else:
            try:
                shape = image_shape(ff)
            except Exception as exc:
                problems.append(
                    Problem("error", str(rig_path), where, f"{ff} is not a readable TIFF ({exc})")
                )
            else:
                if tuple(shape[:2]) != (cam.height, cam.width):
                    problems.append(
                        Problem(
                            "error",
                            str(rig_path),
                            where,
                            f"{ff.name} is {shape[1]} x {shape[0]} px; the camera is "
                            f"{cam.width} x {cam.height}",
                        )
                    )
    if cam.kind != "thermal" and cam.response_coefficients and cam.black_level == 0.0:
        if cam.vignetting_polynomial is not None or cam.flat_field:
            problems.append(
                Problem(
                    "warning",
                    str(rig_path),
                    f"cameras.{name}.black_level",
                    "vignetting is corrected but the black level is 0: the dark offset is "
                    "divided by the vignetting too",
                    'set black_level (DN, or "metadata") if the sensor has one',
                )
            )


def _check_exposure(row, sensor, kind, has_image, columns, line, f, problems) -> None:
    """Exposure of one sensor in one row: a positive number of seconds."""
    col = f"exposure_{sensor}"
    if col not in columns:
        return
    cell = row.get(col, "")
    where = f"line {line}, column {col!r}"
    if cell == "":
        if has_image and kind != "thermal":
            problems.append(
                Problem(
                    "warning",
                    f,
                    where,
                    "no exposure time: BRF cannot be computed for this sensor",
                    f"give the exposure of the {sensor} image in seconds",
                )
            )
        return
    try:
        e = float(cell)
    except ValueError:
        problems.append(
            Problem("error", f, where, f"{cell!r} is not a number (exposure in seconds)")
        )
        return
    if not math.isfinite(e) or e <= 0:
        problems.append(
            Problem(
                "error",
                f,
                where,
                f"exposure {cell} s must be > 0",
                "give the exposure time in seconds, or leave the cell empty",
            )
        )
        return
    if e <= MAX_EXPOSURE_S.get(kind, RUN_MAX_EXPOSURE_S):
        return
    msg = f"exposures are in seconds: {e:g} looks like milliseconds ({e / 1000:g} s)"
    fix = f"write {e / 1000:g} in {col}, or convert the whole column if it is in ms"
    if e > RUN_MAX_EXPOSURE_S:
        problems.append(
            Problem(
                "error",
                f,
                where,
                f"{msg}; the run ignores exposures over {RUN_MAX_EXPOSURE_S:g} s, so BRF cannot "
                "be computed for this sensor",
                fix,
            )
        )
    else:
        problems.append(Problem("warning", f, where, msg, fix))


# --------------------------------------------------------------------------------------
# Image content: a sample of each sensor's images against rig.toml
# --------------------------------------------------------------------------------------
#
# A finding shared by every sampled image of a sensor is the camera's: it is reported on its
# rig.toml key (an error there stops the run: every capture would be wrong).  A finding of
# only some images is theirs: it is reported on their manifest cells ("line N, column ...",
# the run flags those captures and goes on).


def _spread(items: list, k: int) -> list:
    """``k`` items spread evenly over the list (first and last included)."""
    n = len(items)
    if n <= k:
        return list(items)
    if k == 1:
        return [items[0]]
    return [items[i] for i in sorted({round(j * (n - 1) / (k - 1)) for j in range(k)})]


@dataclass
class _Sample:
    """The images read of one sensor and where to report their problems."""

    name: str
    cam: CameraConfig
    read: list[tuple[int, Path, ImageSummary]]
    rig_file: str
    cap_label: str
    cap_file: str
    problems: list[Problem]

    def origin(self, line: int, img: Path) -> str:
        return f"{img.name} ({self.cap_label} line {line})"

    def share(self, k: int, n: int | None = None) -> str:
        n = len(self.read) if n is None else n
        if n == 1:
            return "the sampled image"
        return f"all {n} sampled images" if k == n else f"{k} of the {n} sampled images"

    def report(
        self,
        severity: str,
        key: str,
        hits: list[tuple[int, Path, ImageSummary]],
        n: int,
        camera_msg,
        image_msg,
        camera_fix: str,
        image_fix: str,
    ) -> None:
        """On the rig key when all ``n`` images concerned show it, else on each image's cell;
        ``camera_msg(line, img, m)`` and ``image_msg(m)`` write the message."""
        if not hits:
            return
        if len(hits) == n:
            line, img, m = hits[0]
            self.problems.append(
                Problem(
                    severity,
                    self.rig_file,
                    key,
                    camera_msg(line, img, m),
                    camera_fix,
                    from_data=True,
                )
            )
            return
        for line, img, m in hits:
            self.problems.append(
                Problem(
                    severity,
                    self.cap_file,
                    f"line {line}, column {self.name!r}",
                    f"{img.name}: {image_msg(m)} (the other sampled {self.name} images are not)",
                    image_fix,
                )
            )


def _check_image_content(
    rig: RigConfig,
    samples: dict[str, list[tuple[int, Path]]],
    rig_file: str,
    cap_label: str,
    cap_file: str,
    problems: list[Problem],
) -> None:
    """Read a few images per sensor: bit depth, thermal °C, band centre in the metadata; an
    image whose pixels cannot be read is an error of its manifest cell."""
    sensors = [s for s in samples if samples[s]]
    if not sensors:
        return
    per = max(1, min(IMAGES_PER_SENSOR, MAX_IMAGE_READS // len(sensors)))
    for name in sensors:
        read = []
        for line, img in _spread(samples[name], per):
            try:
                read.append((line, img, image_summary(img)))
            except Exception as exc:  # the readers raise many types for corrupt files
                # its header read (the size check): the pixel data are damaged
                problems.append(
                    Problem(
                        "error",
                        cap_file,
                        f"line {line}, column {name!r}",
                        f"{img.name}: the header reads but the pixels do not "
                        f"({type(exc).__name__}: {exc}); the run flags the capture "
                        f"unreadable:{name}",
                        "copy the image again from the camera (a damaged or truncated file?)",
                    )
                )
                continue
        if not read:
            continue
        cam = rig.cameras[name]
        s = _Sample(name, cam, read, rig_file, cap_label, cap_file, problems)
        if cam.kind == "thermal":
            _check_thermal(s)
        else:
            _check_bit_depth(s)
        if cam.kind == "mono" and cam.band_nm is not None:
            _check_band(s)
        _check_encoding(s)


def _bits_for(value: float) -> int:
    for b in _BIT_DEPTHS:
        if value <= 2**b - 1:
            return b
    return min(32, max(1, math.ceil(math.log2(value + 1))))


def _check_bit_depth(s: _Sample) -> None:
    """Digital numbers against ``bit_depth``: values above full scale, fewer bits in the
    files than declared, float data of 0-1, data in the bottom bits only."""
    bd = s.cam.bit_depth
    if bd is None:
        return
    full = 2**bd - 1
    key = f"cameras.{s.name}.bit_depth"
    valued = [x for x in s.read if x[2].maximum is not None]
    if not valued:
        return
    over = sorted((x for x in valued if x[2].maximum > full), key=lambda x: -x[2].maximum)
    if over:
        top = over[0][2].maximum
        want = _bits_for(top)
        s.report(
            "error",
            key,
            over,
            len(valued),
            lambda line, img, m: (
                f"bit_depth = {bd} (full scale {full}) but {s.origin(line, img)} has values up "
                f"to {m.maximum:g} ({m.dtype}; {s.share(len(over), len(valued))} exceed {full}): "
                f"the run would count every pixel above {full} as saturated"
            ),
            lambda m: (
                f"values up to {m.maximum:g} ({m.dtype}) exceed the full scale {full} of "
                f"bit_depth = {bd}: the run will call the image saturated"
            ),
            f"set bit_depth = {want} in [cameras.{s.name}]: the data need {want} bits",
            "check this image (another camera or bit depth?)",
        )
        return
    line, img, m = max(valued, key=lambda x: x[2].maximum)
    top = m.maximum
    integer = np.issubdtype(m.dtype, np.integer)
    bits = m.dtype.itemsize * 8
    if integer and bits < bd:
        s.problems.append(
            Problem(
                "warning",
                s.rig_file,
                key,
                f"the images are {m.dtype} ({bits}-bit, largest value {top:g} in "
                f"{s.origin(line, img)}) but bit_depth = {bd}: either the camera writes "
                f"{bits}-bit images, or its {bd}-bit samples were cut to their top {bits} "
                f"bits; saturation (at {full}) can never be detected",
                f"set bit_depth = {bits} in [cameras.{s.name}] if the camera writes {bits}-bit "
                "images, else give the native images",
            )
        )
        return
    unit = [x for x in valued if np.issubdtype(x[2].dtype, np.floating) and x[2].maximum <= 1.0]
    if unit:
        s.report(
            "error",
            key,
            unit,
            len(valued),
            lambda line, img, m: (
                f"the images are {m.dtype} with values up to {m.maximum:g} "
                f"({s.origin(line, img)}): reflectance or normalised values, not {bd}-bit "
                "digital numbers; the run would judge them black"
            ),
            lambda m: (
                f"{m.dtype} values up to {m.maximum:g}, not {bd}-bit digital numbers: the run "
                "will judge it black"
            ),
            "give the camera's raw digital numbers: integer TIFFs at native bit depth",
            "give the camera's raw digital numbers for this image",
        )
        return
    if integer and bd > 8 and top < (full + 1) / 16:
        want = _bits_for(top)
        s.problems.append(
            Problem(
                "warning",
                s.rig_file,
                key,
                f"the largest value of {s.share(len(valued), len(valued))} is {top:g}, "
                f"{top / full:.1%} of the full scale {full} of bit_depth = {bd}: {want}-bit "
                "data with a wrong bit_depth, or badly under-exposed? (the run judges an image "
                "black below 1 % of full scale)",
                f"set bit_depth = {want} in [cameras.{s.name}] if the camera writes {want}-bit "
                "data, else lengthen the exposure",
            )
        )


def _check_thermal(s: _Sample) -> None:
    """Thermal images are float °C, without ``bit_depth``, in a plausible range."""
    lo, hi = THERMAL_RANGE_C
    floats = [x for x in s.read if np.issubdtype(x[2].dtype, np.floating)]
    ints = [x for x in s.read if np.issubdtype(x[2].dtype, np.integer)]
    bd = s.cam.bit_depth
    if floats and bd is not None:
        full = 2**bd - 1

        def black(m: ImageSummary) -> str:
            return (
                " and judge it black" if m.maximum is not None and m.maximum <= 0.01 * full else ""
            )

        s.report(
            "error",
            f"cameras.{s.name}.bit_depth",
            floats,
            len(s.read),
            lambda line, img, m: (
                f"{s.origin(line, img)} is a {m.dtype} image (°C) but bit_depth = {bd} is set: "
                f"the run would check the temperatures as digital numbers of full scale {full}"
                + black(m)
            ),
            lambda m: (
                f"a {m.dtype} image (°C) but bit_depth = {bd}: the run will check the "
                f"temperatures as digital numbers of full scale {full}" + black(m)
            ),
            f"remove bit_depth from [cameras.{s.name}]: thermal images are float °C",
            f"write all {s.name} images alike (float32 °C) and remove bit_depth",
        )
    counts = [
        x for x in ints if x[2].minimum is not None and not lo <= x[2].minimum <= x[2].maximum <= hi
    ]
    whole = [x for x in ints if x not in counts]
    conv = "" if bd is None else f" (bit_depth = {bd} does not convert them)"
    for hits, severity, what, fix in (
        (
            counts,
            "error",
            f"raw counts, not temperatures{conv}",
            "convert the images to float32 °C with the camera's radiometric calibration",
        ),
        (
            whole,
            "warning",
            "whole degrees, too coarse for canopy temperature and CWSI",
            "write float32 °C images",
        ),
    ):
        for line, img, m in hits[:1]:
            s.problems.append(
                Problem(
                    severity,
                    s.cap_file,
                    f"line {line}, column {s.name!r}",
                    f"{img.name} is an integer ({m.dtype}) image with values {m.minimum:g} to "
                    f"{m.maximum:g} ({s.share(len(hits))}): phenofuse reads thermal images as "
                    f"float °C, these are {what}",
                    fix,
                )
            )
    out = [
        (line, img, m)
        for line, img, m in floats
        if m.minimum is not None and (m.minimum < lo or m.maximum > hi)
    ]
    for line, img, m in out[:1]:
        kelvin = 200.0 <= m.minimum and m.maximum <= 400.0
        s.problems.append(
            Problem(
                "warning",
                s.cap_file,
                f"line {line}, column {s.name!r}",
                f"{img.name} has values {m.minimum:.1f} to {m.maximum:.1f}, outside the "
                f"plausible {lo:g} to {hi:g} °C ({s.share(len(out))}): "
                + ("Kelvin?" if kelvin else "Kelvin or raw counts?"),
                "thermal images must be float °C"
                + ("; subtract 273.15 from Kelvin" if kelvin else ""),
            )
        )


def _numbers(value) -> list[float]:
    parts = value if isinstance(value, list) else re.split(r"[,\s]+", str(value or "").strip())
    out = []
    for v in parts:
        try:
            out.append(float(v))
        except ValueError:
            continue
    return out


def _number(value) -> float | None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    return float(value) if ok else None


def _band_metadata(m: ImageSummary) -> tuple[float, float | None, str] | None:
    """(centre nm, width nm or None, source) of a single-band image's metadata, if any.

    Read from a MicaSense-style XMP packet (``Camera:CentralWavelength`` and
    ``Camera:WavelengthFWHM``, as :mod:`phenofuse.io.micasense` reads them) or a JSON
    ImageDescription with ``band_nm`` (and ``bandwidth_nm``).
    """
    if m.xmp and "CentralWavelength" in m.xmp:
        from phenofuse.io.micasense import parse_xmp

        try:
            xmp = parse_xmp(m.xmp)
        except Exception:  # not XML: no metadata to compare
            xmp = {}
        centre = _numbers(xmp.get("Camera:CentralWavelength"))
        width = _numbers(xmp.get("Camera:WavelengthFWHM"))
        if len(centre) == 1:
            return centre[0], width[0] if len(width) == 1 else None, "XMP Camera:CentralWavelength"
    if m.description and m.description.lstrip().startswith("{"):
        try:
            desc = json.loads(m.description)
        except ValueError:
            desc = None
        if isinstance(desc, dict):
            for key in ("band_nm", "center_wavelength_nm", "central_wavelength_nm"):
                centre = _number(desc.get(key))
                if centre is not None:
                    width = _number(desc.get("bandwidth_nm", desc.get("fwhm_nm")))
                    return centre, width, f"ImageDescription {key}"
    return None


def _check_band(s: _Sample) -> None:
    """Band centre of the image metadata against ``band_nm`` (within half the bandwidth)."""
    band, half = s.cam.band_nm, s.cam.bandwidth_nm / 2
    found = [(line, img, m, b) for line, img, m in s.read if (b := _band_metadata(m)) is not None]
    bad = [x for x in found if abs(x[3][0] - band) > half]
    if not bad:
        return
    meta = {id(m): b for _, _, m, b in bad}
    _, _, _, (centre, width, _) = bad[0]

    def said(m: ImageSummary) -> str:
        c, _, source = meta[id(m)]
        return f"gives a band centre of {c:g} nm ({source})"

    s.report(
        "warning",
        f"cameras.{s.name}.band_nm",
        [(line, img, m) for line, img, m, _ in bad],
        len(found),
        lambda line, img, m: (
            f"{s.origin(line, img)} {said(m)}, as {s.share(len(bad), len(found))} with band "
            f"metadata do, but band_nm = {band:g} ± {half:g} nm: images of another band in "
            f"column {s.name!r}, or a wrong band_nm?"
        ),
        lambda m: f"{said(m)}, not band_nm = {band:g} ± {half:g} nm: a file of another band?",
        f"check that column {s.name!r} of {s.cap_label} holds the {band:g} nm images, else set "
        f"band_nm = {centre:g}"
        + (f" and bandwidth_nm = {width:g}" if width else "")
        + f" in [cameras.{s.name}]",
        f"check that this cell holds the {band:g} nm image of the capture",
    )


def _check_encoding(s: _Sample) -> None:
    """8-bit JPEG / PNG images (sRGB-encoded): the run uses them and flags them."""
    hits = [x for x in s.read if x[2].encoding == "srgb"]
    fmt = hits[0][2].file_format if hits else "jpeg"
    s.report(
        "warning",
        f"cameras.{s.name}",
        hits,
        len(s.read),
        lambda line, img, m: (
            f"{s.origin(line, img)} ({s.share(len(hits))}): "
            + nonlinear_message(s.name, m.file_format)
        ),
        lambda m: nonlinear_message(s.name, m.file_format),
        f"give the camera's linear digital numbers (TIFF or 16-bit PNG) for {s.name}"
        + (" if its BRF is wanted" if s.cam.kind != "rgb" else "")
        + f", or accept the nonlinear_{fmt} flag",
        "give this image as TIFF or 16-bit PNG",
    )


def _ils_needs(rig: RigConfig, rig_path: Path) -> dict[str, tuple[str, tuple[float, float]]]:
    """What an ILS record must cover: ``[ils] range_nm`` (the cloudiness index) and each
    band's filter window or measured filter curve. ``{need: (rig.toml key, (lo, hi))}``."""
    lo, hi = (float(x) for x in rig.ils.range_nm)
    needs = {"cloudiness": ("ils.range_nm", (lo, hi))}
    for name, cam in rig.cameras.items():
        if cam.kind != "mono" or cam.band_nm is None:
            continue
        window = (cam.band_nm - cam.bandwidth_nm / 2, cam.band_nm + cam.bandwidth_nm / 2)
        key = f"cameras.{name}.band_nm"
        if cam.filter_curve:
            try:
                window = read_filter_curve(cam.filter_curve, rig_path.parent).range_nm
                key = f"cameras.{name}.filter_curve"
            except SpectrumError:  # reported by _check_rig
                pass
        needs[name] = (key, window)
    return needs


def _check_ils_coverage(
    captures: list, rig: RigConfig, rig_file: str, cap_file: str, problems: list[Problem]
) -> None:
    """First and last wavelength of a few ILS records against what the run integrates:
    ``[ils] range_nm`` for the cloudiness index, each band's window for its irradiance."""
    rows = [(c.line, c.ils_path) for c in captures if c.ils_path is not None]
    rows = [(line, path) for line, path in rows if path.is_file()]
    if not rows:
        return
    needs = _ils_needs(rig, Path(rig_file))
    read: list[tuple[int, Path, tuple[float, float]]] = []
    for line, path in _spread(rows, ILS_SAMPLES):
        try:
            read.append((line, path, read_ils_spectrum(path).range_nm))
        except SpectrumError as exc:
            problems.append(
                Problem(
                    "warning",
                    cap_file,
                    f"line {line}, column 'ils'",
                    f"{exc}: the run uses the panel irradiance instead, and gives no "
                    "cloudiness index",
                    "write the ILS record as CSV wavelength_nm,irradiance_w_m2_nm",
                )
            )
    for need, (key, (lo, hi)) in needs.items():
        short = [(ln, p, r) for ln, p, r in read if r[0] > lo + 0.5 or r[1] < hi - 0.5]
        if not short:
            continue
        line, path, (a, b) = short[0]
        if need == "cloudiness":
            what = (
                f"[ils] range_nm is {lo:g}-{hi:g} nm: the run computes the cloudiness index "
                "from the irradiance over the covered part divided by that part's share of the "
                "range's irradiance in the ASTM G173-03 reference spectrum, and gives none "
                "when the share is under half (qc ils_coverage:cloudiness)"
            )
            fix = (
                "record the ILS over range_nm (a narrower range_nm would change the index's "
                "scale: overcast_ct = 0.90 is for 350-1000 nm)"
            )
        else:
            what = (
                f"the {need} band needs {lo:g}-{hi:g} nm: its irradiance cannot come from "
                f"the ILS, so the BRF of these captures fails (qc ils_range:{need})"
            )
            fix = f"record the ILS over {lo:g}-{hi:g} nm or wider"
        if len(short) == len(read):
            where, file = key, rig_file
            sampled = "the sampled one" if len(read) == 1 else f"all {len(read)} sampled"
            msg = (
                f"the ILS records cover {a:g}-{b:g} nm ({sampled}, e.g. {path.name}, line "
                f"{line} of the manifest) but {what}"
            )
        else:
            for ln, pth, (x, y) in short:
                problems.append(
                    Problem(
                        "warning",
                        cap_file,
                        f"line {ln}, column 'ils'",
                        f"{pth.name} covers {x:g}-{y:g} nm (the other sampled ILS records "
                        f"do not fall short) but {what}",
                        fix,
                    )
                )
            continue
        problems.append(Problem("warning", file, where, msg, fix))


def _validate_weather(df, p: Path, problems: list[Problem]) -> None:
    ranges = {
        "air_temperature_c": (-50, 60, "°C"),
        "relative_humidity_pct": (0, 100, "%"),
        "wind_speed_m_s": (0, 60, "m/s"),
        "sw_direct_w_m2": (0, 1400, "W/m²"),
        "sw_diffuse_w_m2": (0, 1000, "W/m²"),
        "precipitation_mm": (0, 500, "mm"),
    }
    ranges = {c: r for c, r in ranges.items() if c in df.columns}
    # Plain lists, not DataFrame.iterrows: a season of 10-minute records is checked in
    # milliseconds (validation runs before every run).
    columns = {c: df[c].tolist() for c in ("time", *ranges)}
    rh_max = 0.0
    for i in range(len(df)):
        line = i + 2
        try:
            parse_time(columns["time"][i])
        except ValueError as exc:
            problems.append(Problem("error", str(p), f"line {line}, column 'time'", str(exc)))
        for col, (lo, hi, unit) in ranges.items():
            v = columns[col][i]
            if v == "":
                continue
            try:
                x = float(v)
            except ValueError:
                problems.append(
                    Problem(
                        "error",
                        str(p),
                        f"line {line}, column {col!r}",
                        f"{v!r} is not a number ({unit})",
                    )
                )
                continue
            if col == "relative_humidity_pct":
                rh_max = max(rh_max, x)
            if not lo <= x <= hi:
                kelvin = col == "air_temperature_c" and x > 200
                problems.append(
                    Problem(
                        "error",
                        str(p),
                        f"line {line}, column {col!r}",
                        f"{x:g} is outside the plausible range {lo}–{hi} {unit}"
                        + (" (Kelvin given?)" if kelvin else ""),
                        "give °C: subtract 273.15 from Kelvin" if kelvin else "",
                    )
                )
    if len(df) > 3 and 0 < rh_max <= 1.0:
        problems.append(
            Problem(
                "error",
                str(p),
                "column 'relative_humidity_pct'",
                "all values are <= 1: relative humidity is expected in percent "
                "(0-100), not as a fraction",
                "multiply the column by 100",
            )
        )


def _validate_references(df, p: Path, plot_ids, problems: list[Problem]) -> None:
    """references.csv: the checks of :func:`phenofuse.agronomy.references.reference_problems`
    (variables, units, plots, dates, values), one problem per cell."""
    from phenofuse.agronomy.references import reference_problems

    for rp in reference_problems(df, str(p), plot_ids):
        where = "" if rp.line is None else rp.where
        problems.append(Problem("error", str(p), where, rp.message, rp.fix))
