"""``phenofuse calibrate response``: camera response curves from reflectance-panel images.

Inputs (docs/methods/calibration.md#response-curves, thesis Ch. VII §4.2.2): ~50 images of
the 4-target panel per multispectral camera at different exposure times, each with the ILS
spectrum recorded with it. Images are listed by ``--images``:

* a CSV with columns ``image, camera, exposure`` (seconds) and optionally ``ils`` (the ILS
  file of that image) and ``capture_id``;
* a campaign ``captures.csv`` (one row per capture, a path column per camera,
  ``exposure_<camera>`` and ``ils`` columns; only ``kind = panel`` rows when a ``kind``
  column exists), as the simulator's calibration preset writes it;
* a folder or glob of TIFF images named ``<capture>_<camera>.tif`` whose EXIF
  ``ExposureTime`` tag gives the exposure.

The ILS spectrum of an image is its CSV row's ``ils`` file; else ``--ils``: one spectrum
file for every image, or a folder / glob of files matched by capture id (file stem =
capture id). Relative paths in a CSV are resolved against the CSV's folder (then its
parent).

For every mono camera of ``rig.toml`` with images the response ``DN = Σ c_k Hlens^k`` is
fitted through the origin (:func:`phenofuse.calibrate.response.calibrate_camera`). Printed:
one line per camera (band, R², RMSE, samples used and dropped, change of ``c_1`` from
rig.toml's, the coefficients in full), then what was left out: images saturated or black as
a whole (share of pixels at the bit depth's full scale / near 0, with the fix), without the
panel, and the target samples saturated per target. A camera that cannot be fitted (e.g.
every image saturated) is named with the reason; nothing is written (exit 2) unless
``--keep-going`` (the others written, exit 1). With ``--write`` (default) the coefficients
and model are written into ``rig.toml`` (every other key kept; the previous file saved as a
dated backup; atomic replace), ``--dry-run`` only prints. ``--plot`` saves the fits
(samples, curve, R² per camera). docs/calibration.md: protocol and a worked example.

Note: the coefficients are relative to the ILS calibration. A recorded spectrum that is
``f`` times the true one gives ``c_1 / f``; BRF is unaffected (the same ILS scales both
``Hlens`` and ``E_band``) and the per-date panel correction removes date-to-date drift.
"""

from __future__ import annotations

import glob as globlib
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import pandas as pd
import tifffile
import typer
from rich.console import Console

from phenofuse.calibrate.response import (
    PanelShot,
    ResponseFit,
    ResponseFitParams,
    calibrate_camera,
    response_figure,
    summarise_issues,
)
from phenofuse.calibrate.rigfile import write_rig_toml
from phenofuse.config import PanelConfig, RigConfig
from phenofuse.io.spectra import Spectrum, SpectrumError, read_filter_curve, read_ils_spectrum

__all__ = [
    "ImageRecord",
    "fit_responses",
    "list_images",
    "response",
    "response_fields",
    "update_rig_toml",
]

console = Console(stderr=True, soft_wrap=True)

_TIFF_SUFFIXES = (".tif", ".tiff")


@dataclass(frozen=True)
class ImageRecord:
    """One panel image to use: file, camera, exposure (s), capture id, ILS file or None."""

    path: Path
    camera: str
    exposure_s: float
    capture_id: str
    ils: Path | None = None


def _resolve(path: str, base: Path) -> Path:
    p = Path(path)
    if p.is_absolute():
        return p
    for root in (base, base.parent):
        if (root / p).exists():
            return root / p
    return base / p


def _capture_of(path: Path, camera: str) -> str:
    stem = path.stem
    return stem[: -len(camera) - 1] if stem.endswith("_" + camera) else stem


def _exif_exposure(path: Path) -> float | None:
    with tifffile.TiffFile(path) as tif:
        tag = tif.pages[0].tags.get("ExifTag")
        if tag is None:
            tag = tif.pages[0].tags.get(34665)
        exif = tag.value if tag is not None else None
    if not isinstance(exif, dict) or "ExposureTime" not in exif:
        return None
    value = exif["ExposureTime"]
    if isinstance(value, tuple):
        return float(value[0]) / float(value[1]) if value[1] else None
    return float(value)


def list_images(images: str, cameras: list[str]) -> list[ImageRecord]:
    """The panel images of ``--images`` (CSV, campaign captures.csv, folder or glob).

    Parameters
    ----------
    images
        The ``--images`` argument.
    cameras
        Camera names of rig.toml (to find the camera of a file named ``<capture>_<camera>``
        and the path columns of a captures.csv).

    Returns
    -------
    list of ImageRecord

    Raises
    ------
    ValueError
        Unreadable listing, missing columns or exposures (message names the file).
    """
    src = Path(images)
    if src.suffix.lower() == ".csv" and src.is_file():
        df = pd.read_csv(src, dtype=str, keep_default_na=False)
        base = src.parent
        out: list[ImageRecord] = []
        if {"image", "camera", "exposure"} <= set(df.columns):
            for i, row in enumerate(df.itertuples(index=False), start=2):
                r = row._asdict()
                try:
                    exposure = float(r["exposure"])
                except ValueError as exc:
                    raise ValueError(f"{src}, row {i}: exposure {r['exposure']!r}") from exc
                path = _resolve(r["image"], base)
                out.append(
                    ImageRecord(
                        path,
                        r["camera"],
                        exposure,
                        r.get("capture_id") or _capture_of(path, r["camera"]),
                        _resolve(r["ils"], base) if r.get("ils") else None,
                    )
                )
            return out
        wide = [c for c in cameras if c in df.columns and f"exposure_{c}" in df.columns]
        if "capture_id" not in df.columns or not wide:
            raise ValueError(
                f"{src}: expected columns image, camera, exposure (one row per image) or a "
                "captures.csv (capture_id, <camera>, exposure_<camera>, ils)"
            )
        if "kind" in df.columns:
            df = df[df["kind"] == "panel"]
        for row in df.to_dict("records"):
            ils = _resolve(row["ils"], base) if row.get("ils") else None
            for cam in wide:
                if not row[cam] or not row[f"exposure_{cam}"]:
                    continue
                out.append(
                    ImageRecord(
                        _resolve(row[cam], base),
                        cam,
                        float(row[f"exposure_{cam}"]),
                        row["capture_id"],
                        ils,
                    )
                )
        return out
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in _TIFF_SUFFIXES)
    else:
        files = sorted(Path(p) for p in globlib.glob(images))
    if not files:
        raise ValueError(f"{images}: no image found")
    out = []
    by_length = sorted(cameras, key=len, reverse=True)
    for path in files:
        cam = next((c for c in by_length if path.stem.endswith("_" + c)), None)
        if cam is None:
            continue
        exposure = _exif_exposure(path)
        if exposure is None:
            raise ValueError(
                f"{path}: no EXIF ExposureTime; list the images in a CSV (image, camera, exposure)"
            )
        out.append(ImageRecord(path, cam, exposure, _capture_of(path, cam)))
    if not out:
        raise ValueError(f"{images}: no file named <capture>_<camera> for a camera of rig.toml")
    return out


def _ils_lookup(ils: str | None) -> tuple[Spectrum | None, dict[str, Path]]:
    """``--ils``: one spectrum for all images, or capture id -> file."""
    if ils is None:
        return None, {}
    p = Path(ils)
    if p.is_file():
        return read_ils_spectrum(p), {}
    files = sorted(p.glob("*.csv")) if p.is_dir() else sorted(Path(x) for x in globlib.glob(ils))
    if not files:
        raise ValueError(f"--ils {ils}: no ILS file found")
    return None, {f.stem: f for f in files}


def update_rig_toml(
    rig_path: Path, fits: dict[str, ResponseFit], model: Literal["linear", "polynomial"]
) -> Path:
    """Write the fitted coefficients into rig.toml, keeping every other key.

    The previous file is kept as a dated backup
    (:func:`phenofuse.calibrate.rigfile.write_rig_toml`); the new text is validated as a
    :class:`~phenofuse.config.RigConfig` and replaces the file atomically.

    Returns
    -------
    pathlib.Path
        The backup file.
    """
    data = tomllib.loads(rig_path.read_text(encoding="utf-8"))
    return write_rig_toml(rig_path, response_fields(data, fits, model))


def response_fields(
    rig: dict, fits: dict[str, ResponseFit], model: Literal["linear", "polynomial"]
) -> dict:
    """A copy of the ``rig.toml`` content with each fitted camera's ``response_model`` and
    ``response_coefficients`` (DN per (J m-2)^k) set."""
    cams = dict(rig["cameras"])
    for name, fit in fits.items():
        cams[name] = {
            **cams[name],
            "response_model": model,
            "response_coefficients": [float(c) for c in fit.curve.coefficients],
        }
    return {**rig, "cameras": cams}


def fit_responses(
    images: str,
    panel: PanelConfig,
    rig: RigConfig,
    rig_path: Path,
    ils: str | None = None,
    params: ResponseFitParams | None = None,
) -> tuple[dict[str, ResponseFit], dict[str, str], dict[str, list[ImageRecord]]]:
    """Fit the response curve of every multispectral camera with panel images.

    Parameters
    ----------
    images
        ``--images``: a CSV, a captures.csv, a folder or a glob (:func:`list_images`).
    panel
        The reflectance panel.
    rig
        The rig (the cameras' band, bandwidth, full scale and filter curve).
    rig_path
        The rig file (its ``filter_curve`` files are relative to its folder; named in the
        messages).
    ils
        ``--ils`` (one spectrum for every image, or a folder / glob by capture id).
    params
        Fit parameters (default: linear).

    Returns
    -------
    fits : dict
        Camera -> :class:`~phenofuse.calibrate.response.ResponseFit`, by band.
    failed : dict
        Camera -> why it could not be fitted.
    by_camera : dict
        Camera -> its panel images.

    Raises
    ------
    OSError, ValueError
        An unreadable listing, image or spectrum, or no image of a multispectral camera.
    """
    params = params or ResponseFitParams()
    records = list_images(images, list(rig.cameras))
    common_ils, ils_files = _ils_lookup(ils)
    by_camera: dict[str, list[ImageRecord]] = {}
    for rec in records:
        cam = rig.cameras.get(rec.camera)
        if cam is not None and cam.kind == "mono" and cam.band_nm is not None:
            by_camera.setdefault(rec.camera, []).append(rec)
    if not by_camera:
        raise ValueError(f"{images}: no image of a multispectral camera of {rig_path}")
    spectra: dict[Path, Spectrum] = {}

    def spectrum_of(rec: ImageRecord) -> Spectrum:
        path = rec.ils or ils_files.get(rec.capture_id)
        if path is None:
            if common_ils is None:
                raise ValueError(f"{rec.path}: no ILS spectrum (give --ils or an ils column)")
            return common_ils
        if path not in spectra:
            spectra[path] = read_ils_spectrum(path)
        return spectra[path]

    fits: dict[str, ResponseFit] = {}
    failed: dict[str, str] = {}
    for name in sorted(by_camera, key=lambda n: rig.cameras[n].band_nm or 0):
        cam = rig.cameras[name]
        try:
            shots = [
                PanelShot(tifffile.imread(r.path), r.exposure_s, spectrum_of(r), r.path.name)
                for r in by_camera[name]
            ]
            filt = (
                read_filter_curve(cam.filter_curve, rig_path.parent) if cam.filter_curve else None
            )
            fits[name] = calibrate_camera(
                shots,
                panel,
                float(cam.band_nm),
                float(cam.bandwidth_nm),
                float(cam.max_dn),
                params,
                filt,
            )
        except (OSError, SpectrumError):
            raise
        except ValueError as exc:
            failed[name] = str(exc)
    return fits, failed, by_camera


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error[/]: {message}")
    return typer.Exit(2)


def response(
    images: Annotated[
        str,
        typer.Option(
            "--images",
            help="Panel images: CSV (image, camera, exposure[, ils]), a captures.csv, or a "
            "folder / glob of <capture>_<camera>.tif with EXIF exposure",
        ),
    ],
    panel: Annotated[Path, typer.Option("--panel", help="panel.toml (targets, marker)")],
    rig: Annotated[Path, typer.Option("--rig", help="rig.toml to update")],
    ils: Annotated[
        str | None,
        typer.Option(
            "--ils",
            help="ILS spectrum for every image, or a folder / glob of <capture_id>.csv "
            "(a CSV's ils column wins)",
        ),
    ] = None,
    model: Annotated[
        str, typer.Option("--model", help="Response model: linear or polynomial")
    ] = "linear",
    degree: Annotated[int, typer.Option("--degree", help="Degree of the polynomial model")] = 2,
    write: Annotated[
        bool,
        typer.Option("--write/--dry-run", help="Write the coefficients into rig.toml"),
    ] = True,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Save the fits (PNG) with R² per camera")
    ] = None,
    keep_going: Annotated[
        bool,
        typer.Option(help="Write the fitted cameras when some cannot be fitted (exit 1)"),
    ] = False,
) -> None:
    """Fit the response curve DN = f(Hlens) of every multispectral camera (thesis Eq. 15).

    ~50 panel images per camera at exposure times from well under to just over the
    auto-exposure, each with its ILS spectrum. Saturated or black images and target
    samples are named; a camera without a fit is refused (exit 2, nothing written) unless
    --keep-going. Protocol and output: docs/calibration.md.
    """
    if model not in ("linear", "polynomial"):
        raise _fail(f"--model {model!r}: choose linear or polynomial")
    try:
        rig_cfg = RigConfig.load(rig)
        panel_cfg = PanelConfig.load(panel)
    except (OSError, ValueError) as exc:
        raise _fail(str(exc)) from exc
    params = ResponseFitParams(model=model, degree=degree)  # type: ignore[arg-type]
    try:
        fits, failed, by_camera = fit_responses(images, panel_cfg, rig_cfg, rig, ils, params)
    except (OSError, ValueError) as exc:
        raise _fail(str(exc)) from exc
    for name, why in failed.items():
        console.print(f"{name}: no fit: {why}", markup=False, highlight=False)
    if not fits:
        raise _fail("no response curve could be fitted; nothing written")

    print_table(fits, rig_cfg, model)
    for name, fit in fits.items():
        max_dn = float(rig_cfg.cameras[name].max_dn)
        for line in summarise_issues(fit.issues, len(by_camera[name]), max_dn, params):
            typer.echo(f"  {name}: {line}")
    if failed and not keep_going:
        raise _fail(
            f"no fit for {', '.join(failed)}; nothing written (fix the images named above, "
            "or --keep-going to write the others)"
        )
    if plot is not None:
        fig = response_figure(fits)
        plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(plot, dpi=110)
        console.print(f"saved {plot}")
    if write:
        backup = update_rig_toml(rig, fits, model)  # type: ignore[arg-type]
        console.print(f"wrote {len(fits)} response curve(s) into {rig} (previous: {backup.name})")
    else:
        console.print("dry run: rig.toml unchanged")
    if failed:
        raise typer.Exit(1)


def print_table(fits: dict[str, ResponseFit], rig: RigConfig, model: str) -> None:
    """The fits, one line per camera, coefficients in full (plain text: nothing is cut at
    any terminal width).

    Columns: camera, band (nm), R², RMSE (DN), samples used, samples dropped, change of
    ``c_1`` from rig.toml's, then the coefficients ``c_1 .. c_n`` (DN per (J m-2)^k).
    """
    typer.echo(f"response curves ({model}, intercept 0): DN = sum_k c_k Hlens^k")
    typer.echo(
        f"  {'camera':<9}{'band nm':>8}{'R²':>10}{'RMSE DN':>9}{'samples':>8}{'dropped':>8}"
        f"{'Δc1':>9}  coefficients c1..cn"
    )
    for name, fit in fits.items():
        old = rig.cameras[name].response_coefficients
        change = f"{fit.curve.coefficients[0] / old[0] - 1:+.2%}" if old else "new"
        coefs = ", ".join(repr(float(c)) for c in fit.curve.coefficients)
        typer.echo(
            f"  {name:<9}{rig.cameras[name].band_nm:>8g}{fit.r2:>10.5f}{fit.rmse_dn:>9.2f}"
            f"{fit.n_samples:>8d}{fit.n_dropped:>8d}{change:>9}  {coefs}"
        )
