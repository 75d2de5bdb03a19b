"""Reading and writing image rasters (TIFF), atomically, with clear errors."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tifffile


class InputError(Exception):
    """A problem with one input of one capture: the capture gets a ``qc`` reason.

    Parameters
    ----------
    reason
        Short machine-readable reason, ``<what>:<sensor>`` (e.g. ``unreadable:ms800``).
    message
        One sentence for a person: names the file and what happened.
    fix
        What to do about it, or ``""``.
    """

    def __init__(self, reason: str, message: str, fix: str = ""):
        super().__init__(message)
        self.reason = reason
        self.message = message
        self.fix = fix


def read_image(path: str | Path, sensor: str = "image") -> np.ndarray:
    """Read a TIFF at its native bit depth.

    Parameters
    ----------
    path
        TIFF file.
    sensor
        Sensor name, used in the error reason.

    Returns
    -------
    numpy.ndarray
        ``H x W`` or ``H x W x C`` array, dtype as stored.

    Raises
    ------
    InputError
        ``missing:<sensor>`` when the file does not exist, ``unreadable:<sensor>`` when it is
        not a readable TIFF.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"missing:{sensor}",
            f"{path}: image file not found (fix the path in captures.csv or leave the cell empty)",
        )
    try:
        arr = tifffile.imread(path)
    except Exception as exc:  # tifffile raises many types for corrupt files
        raise InputError(
            f"unreadable:{sensor}", f"{path}: not a readable TIFF ({type(exc).__name__}: {exc})"
        ) from exc
    if arr.ndim < 2 or arr.size == 0:
        raise InputError(
            f"unreadable:{sensor}",
            f"{path}: TIFF holds no image (shape {arr.shape}); corrupt file?",
        )
    if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[2] not in (3, 4):
        arr = np.moveaxis(arr, 0, -1)  # planar RGB -> H x W x C
    return arr


def read_pages(path: str | Path) -> list[np.ndarray]:
    """Every page of a TIFF (a multi-band ``brf.tif`` written by :func:`write_tiff` from a
    list of arrays has one page per band; a single-page image comes back whole)."""
    with tifffile.TiffFile(path) as tif:
        if len(tif.series) == 1 and len(tif.pages) == 1:
            arr = tif.series[0].asarray()
            return [arr[0] if arr.ndim == 3 and arr.shape[0] == 1 else arr]
        return [p.asarray() for p in tif.pages]


def image_shape(path: str | Path) -> tuple[int, ...]:
    """Shape of the first page of a TIFF without reading the pixels."""
    with tifffile.TiffFile(path) as tif:
        return tuple(tif.series[0].shape)


@dataclass(frozen=True)
class ImageSummary:
    """What :func:`image_summary` reads of a TIFF (for ``phenofuse validate``).

    Attributes
    ----------
    shape : tuple of int
        Shape of the first series, as stored.
    dtype : numpy.dtype
        Sample type as stored.
    minimum, maximum : float or None
        Smallest and largest finite sample (None when no sample is finite).
    xmp, description : str or None
        The XMP packet and the ImageDescription text of the first page, if any.
    """

    shape: tuple[int, ...]
    dtype: np.dtype
    minimum: float | None
    maximum: float | None
    xmp: str | None = None
    description: str | None = None


def image_summary(path: str | Path) -> ImageSummary:
    """Shape, dtype, finite value range and text metadata of a TIFF's first series
    (reads its pixels once, keeps none)."""
    with tifffile.TiffFile(path) as tif:
        arr = tif.series[0].asarray()
        tags = tif.pages[0].tags
        text = {}
        for name in ("XMP", "ImageDescription"):
            value = tags[name].value if name in tags else None
            if isinstance(value, bytes):
                value = value.decode("utf-8", "replace")
            text[name] = value if isinstance(value, str) else None
    values = arr[np.isfinite(arr)] if np.issubdtype(arr.dtype, np.floating) else arr
    lo = float(values.min()) if values.size else None
    hi = float(values.max()) if values.size else None
    return ImageSummary(tuple(arr.shape), arr.dtype, lo, hi, text["XMP"], text["ImageDescription"])


def _atomic_target(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)


def write_tiff(
    path: str | Path,
    data: np.ndarray | Sequence[np.ndarray],
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write a TIFF atomically (temporary file + rename).

    Parameters
    ----------
    path
        Destination.
    data
        One array, or a sequence of 2-D arrays written as pages (e.g. one page per band).
    metadata
        Optional JSON-serialisable dict stored in the ImageDescription tag.
    """
    path = Path(path)
    fd, tmp = _atomic_target(path)
    os.close(fd)
    try:
        desc = json.dumps(metadata) if metadata else None
        if isinstance(data, np.ndarray):
            rgb = data.ndim == 3 and data.shape[-1] in (3, 4)
            tifffile.imwrite(
                tmp,
                data,
                description=desc,
                compression="zlib",
                photometric="rgb" if rgb else "minisblack",
            )
        else:  # one page per 2-D array, in one series (read back as C x H x W)
            stack = np.stack([np.asarray(p) for p in data])
            tifffile.imwrite(
                tmp, stack, description=desc, compression="zlib", photometric="minisblack"
            )
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file atomically."""
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, obj: Any) -> Path:
    """Write JSON atomically (indented, UTF-8)."""
    return write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def image_issues(
    image: np.ndarray,
    max_dn: float | None,
    sensor: str,
    saturated_fraction_max: float = 0.02,
    black_fraction_max: float = 0.01,
) -> list[tuple[str, str]]:
    """Sanity checks of one sensor image.

    Parameters
    ----------
    image
        The raw image.
    max_dn
        Saturation level (``2**bit_depth - 1``), None for float images (thermal, °C).
    sensor
        Sensor name (used in the reasons).
    saturated_fraction_max
        Largest share of pixels at ``max_dn`` before the image is flagged saturated.
    black_fraction_max
        Flag the image black when its 99.9th percentile is below this share of full scale.

    Returns
    -------
    list of (reason, message)
        Empty when the image looks usable. Reasons: ``black:<sensor>``,
        ``saturated:<sensor>``, ``nonfinite:<sensor>``.
    """
    issues: list[tuple[str, str]] = []
    arr = np.asarray(image)
    if max_dn is None:
        finite = np.isfinite(arr)
        share = 1.0 - float(finite.mean()) if arr.size else 1.0
        if share > 0.5:
            issues.append(
                (f"nonfinite:{sensor}", f"{share:.0%} of the {sensor} pixels are NaN/inf")
            )
        elif finite.any() and float(np.nanstd(arr[finite])) == 0.0:
            issues.append((f"black:{sensor}", f"the {sensor} image is constant"))
        return issues
    sub = arr[::4, ::4] if arr.size > 1_000_000 else arr
    p999 = float(np.percentile(sub, 99.9))
    if p999 <= black_fraction_max * max_dn:
        issues.append(
            (f"black:{sensor}", f"the {sensor} image is black (99.9th percentile {p999:g} DN)")
        )
        return issues
    sat = float(np.mean(sub >= max_dn))
    if sat > saturated_fraction_max:
        issues.append(
            (
                f"saturated:{sensor}",
                f"{sat:.1%} of the {sensor} pixels are saturated (> {saturated_fraction_max:.1%}): "
                "shorten the exposure",
            )
        )
    return issues
