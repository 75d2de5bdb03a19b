"""Campaign folders from other instruments' files (``phenofuse import ...``).

:func:`import_micasense` turns a folder of MicaSense band TIFFs (``IMG_NNNN_B.tif``, any
depth of sub-folders) into a complete phenofuse campaign folder (docs/data-format.md):

* ``rig.toml``: one mono camera per band, named ``ms<centre nm>``, from the metadata: size,
  focal length, principal point, distortion (OpenCV order), band centre and FWHM, the linear
  response ``c1 = 2^16 / (a1 · FWHM)`` and the camera model (``black_level = "metadata"``,
  vignetting polynomial and centre, row gradient ``[a2, a3]``, ``saturation_dn`` for 12-bit
  data left-justified in 16 bits; docs/methods/radiometry.md#camera-model); rotations from
  ``Camera:RigRelatives`` when every band has them; master = the band nearest 800 nm;
* ``captures.csv``: one row per capture, ``exposure_<sensor>`` (s) and ``gain_<sensor>``
  (``ISO / 100``); captures whose QR code reads a MicaSense panel serial are ``kind = panel``;
* ``panel.toml``: the MicaSense RP02 panel found by its QR code, with the band reflectances
  given by the user (the panel's calibration sheet);
* ``campaign.toml`` (site from the GPS, the ground elevation from the panel captures, the
  registration distance from the flight height above them), ``plots.csv`` (one plot per
  flight) and ``dls.csv`` (the DLS readings, for the record).

What the metadata cannot give is listed in :attr:`ImportReport.missing` (the command prints
it); the written campaign is checked with :func:`phenofuse.validate.validate_campaign`.

The DLS irradiance is **not** written as the ILS record: it is one raw value per band at
the band centre, without the sun-angle and Fresnel corrections of the sensor's orientation
(on ``micasense_rededge_2017`` the Blue DLS reads 1.085 W m-2 nm-1 where the panel gives
0.798), while phenofuse's ILS record is a calibrated spectrum of the downwelling irradiance.
The BRF therefore comes from the panel captures (docs/methods/radiometry.md#panel-irradiance).
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from phenofuse.config import CameraConfig
from phenofuse.geometry import rotation_to_deg
from phenofuse.io.micasense import (
    MICASENSE_SERIAL,
    RP02_PANEL,
    MicaSenseError,
    MicaSenseImage,
    camera_config,
    find_qr_code,
    read_micasense_image,
)
from phenofuse.io.tables import PLOT_COLUMNS, manifest_columns

__all__ = ["ImportError_", "ImportReport", "import_micasense", "parse_panel_reflectance"]

_BAND_FILE = re.compile(r"^(?P<prefix>.+)_(?P<band>\d+)\.tiff?$", re.IGNORECASE)
#: The thesis master is the 800-nm camera: the imported master is the band nearest to it.
MASTER_NM = 800.0
#: Pointing budget of bands whose relative rotation is not calibrated (deg): the RedEdge bands
#: of micasense_rededge_2017 point up to ~0.7 deg apart (ECC, tests/register/test_real.py);
#: twice that is the registration's plausibility budget when the metadata has no RigRelatives.
UNCALIBRATED_POINTING_DEG = 1.5


class ImportError_(ValueError):  # noqa: N801 - not the builtin ImportError
    """The source folder cannot be imported (names the folder and the reason)."""


@dataclass
class ImportReport:
    """What an import wrote and what it could not fill in.

    Attributes
    ----------
    campaign : Path
        The ``campaign.toml`` written.
    captures : list of str
        Capture ids, in time order.
    panel_captures : dict
        Capture id -> decoded panel serial, for the captures marked ``kind = panel``.
    sensors : list of str
        Sensor names of the rig, ascending band.
    master : str
        The master camera.
    written : list of str
        One line per file written.
    missing : list of str
        One line per thing the metadata could not give (what to fill in by hand).
    skipped : list of str
        Files or captures left out, with the reason.
    problems : list
        :class:`phenofuse.validate.Problem` records of the written campaign.
    """

    campaign: Path
    captures: list[str] = field(default_factory=list)
    panel_captures: dict[str, str] = field(default_factory=dict)
    sensors: list[str] = field(default_factory=list)
    master: str = ""
    written: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    problems: list = field(default_factory=list)
    poses_calibrated: bool = False


def parse_panel_reflectance(text: str) -> dict[float, float]:
    """``"475=0.67,560=0.69"`` -> ``{475.0: 0.67, 560.0: 0.69}`` (nm -> reflectance 0-1).

    Raises
    ------
    ValueError
        A pair that is not ``NM=R`` with NM > 0 and 0 < R <= 1.
    """
    out: dict[float, float] = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        nm, sep, rho = part.partition("=")
        try:
            if not sep:
                raise ValueError
            key, value = float(nm), float(rho)
        except ValueError:
            raise ValueError(
                f"{part!r}: expected NM=R pairs, e.g. 475=0.67,560=0.69 (band centre in nm = "
                "panel reflectance 0-1)"
            ) from None
        if not (key > 0 and 0 < value <= 1):
            raise ValueError(f"{part!r}: band centre must be > 0 nm and reflectance in (0, 1]")
        out[key] = value
    if not out:
        raise ValueError("no NM=R pair given")
    return out


@dataclass
class _Capture:
    capture_id: str
    prefix: str
    folder: Path
    images: dict[str, MicaSenseImage]  # sensor -> image
    kind: str = "canopy"
    serial: str | None = None

    @property
    def first(self):
        return next(iter(self.images.values())).metadata


def _find_captures(src: Path, report: ImportReport) -> list[_Capture]:
    groups: dict[tuple[Path, str], list[Path]] = {}
    for path in sorted(src.rglob("*")):
        m = _BAND_FILE.match(path.name)
        if m and path.is_file():
            groups.setdefault((path.parent, m.group("prefix")), []).append(path)
    captures: list[_Capture] = []
    for (folder, prefix), files in groups.items():
        images: dict[str, MicaSenseImage] = {}
        try:
            for f in sorted(files, key=lambda f: int(_BAND_FILE.match(f.name).group("band"))):
                im = read_micasense_image(f)
                name = im.metadata.sensor_name
                if name in images:
                    raise MicaSenseError(f"{f}: a second {name} band in the capture")
                images[name] = im
        except MicaSenseError as exc:
            report.skipped.append(f"{folder / prefix}: {exc}")
            continue
        ids = {im.metadata.capture_id for im in images.values()}
        if len(ids) > 1:
            report.skipped.append(f"{folder / prefix}: band files of different captures")
            continue
        if any(im.metadata.utc_time is None for im in images.values()):
            report.skipped.append(f"{folder / prefix}: no capture time (DateTimeOriginal)")
            continue
        captures.append(_Capture(prefix, prefix, folder, images))
    return captures


def _unique_ids(captures: list[_Capture], src: Path) -> None:
    """Capture id = file prefix (``IMG_0000``); prefixed by its folders where it repeats."""
    counts: dict[str, int] = {}
    for c in captures:
        counts[c.prefix] = counts.get(c.prefix, 0) + 1
    for c in captures:
        if counts[c.prefix] > 1:
            parts = [*c.folder.relative_to(src).parts, c.prefix]
            c.capture_id = re.sub(r"[^A-Za-z0-9._-]", "_", "_".join(parts))


def _detect_panel(c: _Capture, order: Sequence[str]) -> None:
    """A capture whose QR code decodes to a MicaSense panel serial is a panel capture."""
    for name in order:
        if name not in c.images:
            continue
        found = find_qr_code(c.images[name].raw)
        if found is not None and MICASENSE_SERIAL.search(found[0]):
            c.kind = "panel"
            c.serial = MICASENSE_SERIAL.search(found[0]).group(0)
            return


def _rig(captures: list[_Capture], report: ImportReport) -> dict:
    """rig.toml: one camera per band from its first image; rotations from RigRelatives."""
    first: dict[str, MicaSenseImage] = {}
    for c in captures:
        for name, im in c.images.items():
            first.setdefault(name, im)
    sensors = sorted(first, key=lambda n: first[n].metadata.center_wavelength_nm)
    master = min(sensors, key=lambda n: abs(first[n].metadata.center_wavelength_nm - MASTER_NM))
    cameras: dict[str, CameraConfig] = {}
    for name in sensors:
        im = first[name]
        cameras[name] = camera_config(im.metadata, im.raw)
        for c in captures:  # the calibration is the camera's: warn where it changes
            other = c.images.get(name)
            if other is None:
                continue
            a, b = other.metadata, im.metadata
            if (
                a.radiometric_calibration != b.radiometric_calibration
                or a.vignetting_polynomial != b.vignetting_polynomial
                or (a.width, a.height) != (b.width, b.height)
            ):
                report.missing.append(
                    f"{name}: calibration in {a.path} differs from {b.path}; rig.toml keeps "
                    "the first (one rig.toml per camera set)"
                )
                break
    relatives = {n: first[n].metadata.rig_relatives_deg for n in sensors}
    report.poses_calibrated = all(r is not None for r in relatives.values())
    if report.poses_calibrated:
        r_master = _micasense_rotation(relatives[master])
        for name in sensors:
            rel = r_master.T @ _micasense_rotation(relatives[name])
            angles = [round(float(a), 9) + 0.0 for a in rotation_to_deg(rel)]
            cameras[name] = cameras[name].model_copy(update={"rotation_deg": angles})
        report.missing.append(
            "relative positions: RigTranslations not used (the lenses are a few cm apart; "
            "positions left at the master's)"
        )
    else:
        report.missing.append(
            "relative poses: no Camera:RigRelatives in the metadata (firmware "
            f"{first[master].metadata.software or 'unknown'}): poses left at the master's; "
            "the register step finds the band offsets"
        )
    report.sensors, report.master = sensors, master
    dumped = {
        n: c.model_dump(mode="json", exclude_none=True, exclude_defaults=True)
        for n, c in cameras.items()
    }
    for n, d in dumped.items():  # keep the fields a reader looks for, even at their default
        d.setdefault("bandwidth_nm", cameras[n].bandwidth_nm)
    return {"master": master, "cameras": dumped}


def _micasense_rotation(angles_deg: Sequence[float]) -> np.ndarray:
    """MicaSense's rig-relative rotation ``Rx·Ry·Rz`` (``micasense/image.py``)."""
    a, b, c = np.radians(np.asarray(angles_deg, dtype=float))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rx @ ry @ rz


def _panel_toml(
    panels: list[_Capture],
    reflectance: Mapping[float, float] | None,
    rig: dict,
    report: ImportReport,
) -> dict | None:
    serials = sorted({c.serial for c in panels if c.serial})
    if not serials:
        return None
    if len(serials) > 1:
        report.missing.append(
            f"several panels ({', '.join(serials)}): panel.toml describes one; the first is "
            "used for every panel capture"
        )
    serial = serials[0]
    version = int(MICASENSE_SERIAL.search(serial).group(1))
    if version >= 3:
        report.missing.append(
            f"panel {serial}: the layout of MicaSense panels from version 3 on is not known "
            "here: panel.toml not written; describe it (kind = 'qr' or 'region', "
            "docs/data-format.md) and set [paths] panel"
        )
        return None
    if not reflectance:
        report.missing.append(
            f"panel {serial}: no band reflectance given (--panel-reflectance 475=0.67,...; "
            "the values of the panel's calibration sheet; RP02 serials do not encode them): "
            "panel.toml not written, and the canopy captures have no irradiance"
        )
        return None
    cams = rig["cameras"]
    lacking = [
        n
        for n, c in cams.items()
        if not any(abs(nm - c["band_nm"]) <= c["bandwidth_nm"] / 2 for nm in reflectance)
    ]
    if lacking:
        report.missing.append(
            f"panel reflectance: none given for {', '.join(lacking)} (within half the band "
            "width of its centre): those bands get no panel irradiance"
        )
    cx, cy = RP02_PANEL["center"]
    w, h = RP02_PANEL["size"]
    return {
        "kind": "qr",
        "qr_text": serial,
        "marker_size_mm": 1.0,
        "reference_target": "panel",
        "targets": {
            "panel": {
                "center_mm": [cx, cy],
                "size_mm": [w, h],
                "band_reflectance": {f"{nm:g}": float(r) for nm, r in sorted(reflectance.items())},
            }
        },
    }


def _path_cell(image: Path, out: Path, copy_to: Path | None, name: str) -> str:
    if copy_to is not None:
        copy_to.mkdir(parents=True, exist_ok=True)
        dst = copy_to / name
        shutil.copy2(image, dst)
        return dst.relative_to(out).as_posix()
    try:
        return Path(os.path.relpath(image.resolve(), out.resolve())).as_posix()
    except ValueError:  # another drive
        return image.resolve().as_posix()


def _write(path: Path, text: str, report: ImportReport) -> None:
    path.write_text(text, encoding="utf-8")
    report.written.append(str(path))


def import_micasense(
    src_dir: str | Path,
    out_dir: str | Path,
    panel_reflectance: Mapping[float, float] | None = None,
    copy_images: bool = False,
    overwrite: bool = False,
    validate: bool = True,
) -> ImportReport:
    """Write a phenofuse campaign folder for a folder of MicaSense captures.

    Parameters
    ----------
    src_dir
        Folder holding ``IMG_NNNN_B.tif`` band files (searched recursively).
    out_dir
        Campaign folder to write (created).
    panel_reflectance
        Band centre (nm) -> reflectance (0-1) of the panel's grey area, from its calibration
        sheet (e.g. ``{475: 0.67, 560: 0.69, 668: 0.68, 840: 0.61, 717: 0.67}``).
    copy_images
        Copy the images into ``out_dir/images`` (default: captures.csv points at them, by a
        path relative to ``out_dir``).
    overwrite
        Replace an existing campaign.toml in ``out_dir``.
    validate
        Check the written campaign (:func:`phenofuse.validate.validate_campaign`).

    Returns
    -------
    ImportReport

    Raises
    ------
    ImportError_
        No MicaSense capture in ``src_dir``, or ``out_dir`` already holds a campaign.
    """
    src, out = Path(src_dir), Path(out_dir)
    if not src.is_dir():
        raise ImportError_(f"{src}: not a folder")
    if (out / "campaign.toml").exists() and not overwrite:
        raise ImportError_(f"{out / 'campaign.toml'} exists (use overwrite / --force)")
    report = ImportReport(out / "campaign.toml")
    captures = _find_captures(src, report)
    if not captures:
        raise ImportError_(f"{src}: no MicaSense capture (IMG_NNNN_B.tif with XMP metadata)")
    captures.sort(key=lambda c: (c.first.utc_time, c.prefix))
    _unique_ids(captures, src)
    out.mkdir(parents=True, exist_ok=True)
    rig = _rig(captures, report)
    sensors, master = report.sensors, report.master
    order = [master, *[s for s in sensors if s != master]]
    for c in captures:
        _detect_panel(c, order)
    panels = [c for c in captures if c.kind == "panel"]
    canopy = [c for c in captures if c.kind == "canopy"]
    report.captures = [c.capture_id for c in captures]
    report.panel_captures = {c.capture_id: c.serial or "" for c in panels}

    header = (
        f"# written by 'phenofuse import micasense' from {src.resolve()}\n"
        f"# camera {captures[0].first.camera_model or 'MicaSense'} serial "
        f"{captures[0].first.camera_serial or '?'}, firmware "
        f"{captures[0].first.software or '?'}\n"
        "# response_coefficients = 2^16 / (a1 * FWHM) (a1 = RadiometricCalibration[0]);\n"
        "# camera model: docs/methods/radiometry.md#camera-model\n"
    )
    _write(out / "rig.toml", header + tomli_w.dumps(rig), report)

    panel = _panel_toml(panels, panel_reflectance, rig, report)
    if panel is not None:
        text = (
            "# MicaSense RP02 panel found by its QR code; center_mm and size_mm are in units\n"
            "# of the QR code's side (marker_size_mm = 1): the grey area's layout measured on\n"
            "# RP02 captures (phenofuse.io.micasense.RP02_PANEL)\n" + tomli_w.dumps(panel)
        )
        _write(out / "panel.toml", text, report)
    elif not panels:
        report.missing.append(
            "panel captures: no QR code of a MicaSense panel found: no irradiance for the BRF "
            "(add the panel captures to the source folder)"
        )

    # The plots: one per flight (MicaSense captures know no plots).
    flights = {c.capture_id: (c.first.flight_id or "flight") for c in canopy}
    plot_ids = sorted(set(flights.values()))
    plots = [",".join(PLOT_COLUMNS)] + [f"{p},{out.name},1," for p in plot_ids]
    _write(out / "plots.csv", "\n".join(plots) + "\n", report)
    if canopy:
        report.missing.append(
            f"plots: one per flight ({', '.join(plot_ids)}); assign the canopy captures to "
            "your plots in captures.csv and describe them in plots.csv (with sowing_date and "
            "variety)"
        )

    copy_to = out / "images" if copy_images else None
    columns = manifest_columns(sensors, gains=True)
    rows = [",".join(columns)]
    dls = [
        "capture_id,sensor,band_nm,dls_spectral_irradiance_w_m2_nm,dls_yaw_rad,dls_pitch_rad,"
        "dls_roll_rad,dls_serial"
    ]
    for c in captures:
        cells = {k: "" for k in columns}
        cells["capture_id"] = c.capture_id
        cells["plot_id"] = flights.get(c.capture_id, "")
        cells["time"] = c.first.utc_time.isoformat()
        cells["kind"] = c.kind
        for name, im in c.images.items():
            m = im.metadata
            cells[name] = _path_cell(
                Path(m.path), out, copy_to, f"{c.capture_id}_{name}{Path(m.path).suffix}"
            )
            cells[f"exposure_{name}"] = f"{m.exposure_s:.9g}"
            cells[f"gain_{name}"] = f"{m.gain:g}"
            if m.dls_irradiance_w_m2_nm is not None:
                ypr = m.dls_yaw_pitch_roll_rad or ("", "", "")
                dls.append(
                    f"{c.capture_id},{name},{m.center_wavelength_nm:g},"
                    f"{m.dls_irradiance_w_m2_nm:.9g},{','.join(f'{v:.9g}' for v in ypr)},"
                    f"{m.dls_serial or ''}"
                )
        missing_bands = [s for s in sensors if s not in c.images]
        if missing_bands:
            report.missing.append(f"{c.capture_id}: no {', '.join(missing_bands)} image")
        rows.append(",".join(cells[k] for k in columns))
    _write(out / "captures.csv", "\n".join(rows) + "\n", report)
    if len(dls) > 1:
        _write(out / "dls.csv", "\n".join(dls) + "\n", report)
        report.missing.append(
            "ILS record: the DLS readings (dls.csv, for the record) are raw single values per "
            "band without the sun-angle correction of the sensor's orientation, not a "
            "calibrated spectrum: no 'ils' is written, the BRF uses the panel captures' "
            "irradiance"
        )

    _write(
        out / "campaign.toml", _campaign_toml(out, captures, panels, canopy, panel, report), report
    )
    if validate:
        from phenofuse.validate import validate_campaign

        report.problems = list(validate_campaign(out / "campaign.toml").problems)
    return report


def _campaign_toml(
    out: Path,
    captures: list[_Capture],
    panels: list[_Capture],
    canopy: list[_Capture],
    panel,
    report,
) -> str:
    lat = [c.first.latitude_deg for c in captures if c.first.latitude_deg is not None]
    lon = [c.first.longitude_deg for c in captures if c.first.longitude_deg is not None]
    site: dict = {"timezone": "UTC"}
    if lat and lon:
        site["latitude"] = round(float(np.median(lat)), 7)
        site["longitude"] = round(float(np.median(lon)), 7)
    else:
        site["latitude"], site["longitude"] = 0.0, 0.0
        report.missing.append(
            "site: no GPS position in the metadata: set [site] latitude, longitude"
        )
    ground = [c.first.altitude_m for c in panels if c.first.altitude_m is not None]
    flight = [c.first.altitude_m for c in canopy if c.first.altitude_m is not None]
    doc: dict = {
        "campaign": {
            "name": out.name,
            "description": "imported by 'phenofuse import micasense'",
        },
        "site": site,
        "paths": {
            "rig": "rig.toml",
            "captures": "captures.csv",
            "plots": "plots.csv",
            "output": "results",
        },
    }
    if panel is not None:
        doc["paths"]["panel"] = "panel.toml"
    if ground:
        site["elevation_m"] = round(float(np.median(ground)), 3)
        if flight:
            height = float(np.median(flight)) - site["elevation_m"]
            if height > 0:
                doc["registration"] = {"default_distance_m": round(height, 2)}
                if not report.poses_calibrated:
                    budget = 1000.0 * height * np.tan(np.radians(UNCALIBRATED_POINTING_DEG))
                    doc["registration"]["plausibility"] = {
                        "max_deviation_mm": round(float(budget), 1),
                        "max_off_plane_mm": round(float(budget), 1),
                    }
                    report.missing.append(
                        "band pointing: not calibrated (no RigRelatives): [registration."
                        f"plausibility] budgets set to {UNCALIBRATED_POINTING_DEG:g} deg at "
                        f"{height:.1f} m ({budget:.0f} mm) so that ECC may align the bands"
                    )
                else:
                    report.missing.append(
                        "registration: check [registration.plausibility] max_deviation_mm (a "
                        f"close-range budget) against the pose calibration at {height:.1f} m"
                    )
    else:
        report.missing.append(
            "site elevation: no panel capture on the ground to take it from: [site] "
            "elevation_m = 0; [registration] default_distance_m left at its default"
        )
    report.missing.append(
        "time zone: not in the metadata (times are UTC): set [site] timezone to the site's "
        "IANA zone (it decides the local date that pairs panel and canopy captures)"
    )
    return (
        "# written by 'phenofuse import micasense'; site from the GPS (elevation from the panel\n"
        "# captures on the ground), registration distance = flight height above them\n"
        + tomli_w.dumps(doc)
    )
