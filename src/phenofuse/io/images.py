"""Reading and writing image rasters, atomically, with clear errors.

Sensor images are read from TIFF (any bit depth, the camera's native digital numbers), PNG
(8 or 16 bit) and JPEG (8 bit), colour as R, G, B. A TIFF and a 16-bit PNG are taken as
linear; an 8-bit JPEG or PNG as sRGB-encoded (JPEG/JFIF and PNG without a ``gAMA`` chunk of
1.0 are sRGB by their standards): :func:`read_image` returns a :class:`SensorImage` whose
``encoding`` says which, and :func:`image_issues` flags the sRGB ones (``nonlinear_jpeg:`` /
``nonlinear_png:``): their digital numbers are not proportional to radiance. Products are
written as TIFF only.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tifffile

#: File suffixes of the sensor images phenofuse reads (any case).
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg")
_MAGIC = {b"II*\x00": "tiff", b"MM\x00*": "tiff", b"II+\x00": "tiff", b"MM\x00+": "tiff"}


class SensorImage(np.ndarray):
    """A sensor image: a numpy array that remembers its file format and encoding.

    Attributes
    ----------
    file_format : str
        ``"tiff"``, ``"png"`` or ``"jpeg"``.
    encoding : str
        ``"linear"`` (digital numbers proportional to radiance) or ``"srgb"`` (8-bit JPEG or
        PNG: the sRGB transfer curve, :func:`phenofuse.segment.plant.linearise_srgb`).
    """

    file_format: str = "tiff"
    encoding: str = "linear"

    def __array_finalize__(self, obj) -> None:
        self.file_format = getattr(obj, "file_format", "tiff")
        self.encoding = getattr(obj, "encoding", "linear")

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kwargs):
        # Arithmetic and reductions give plain arrays and scalars: only the image itself
        # (and its views, crops) carries the encoding.
        plain = tuple(np.asarray(x) if isinstance(x, SensorImage) else x for x in inputs)
        if out is None:
            return getattr(ufunc, method)(*plain, **kwargs)
        kwargs["out"] = tuple(np.asarray(x) if isinstance(x, SensorImage) else x for x in out)
        getattr(ufunc, method)(*plain, **kwargs)
        return out[0] if len(out) == 1 else out  # in place (a += 1): the arrays given


def encoding_of(image: np.ndarray) -> str:
    """``"srgb"`` for an 8-bit JPEG or PNG read by :func:`read_image`, else ``"linear"``."""
    return getattr(image, "encoding", "linear")


def image_format(path: str | Path) -> str | None:
    """``"tiff"``, ``"png"`` or ``"jpeg"`` from the file's first bytes (None: none of them)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return None
    if head[:4] in _MAGIC:
        return "tiff"
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if head.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    return None


def _png_is_linear(path: Path) -> bool:
    """An 8-bit PNG whose ``gAMA`` chunk says 1.0 (linear); any other is sRGB."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            gamma = im.info.get("gamma")
    except OSError:
        return False
    return gamma is not None and abs(float(gamma) - 1.0) < 0.05


def _read_png_jpeg(path: Path, fmt: str) -> np.ndarray:
    """A PNG or JPEG at its stored bit depth, colour as R, G, B (alpha dropped)."""
    import cv2

    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError("OpenCV cannot decode it")
    if arr.ndim == 3:
        code = cv2.COLOR_BGRA2RGB if arr.shape[2] == 4 else cv2.COLOR_BGR2RGB
        arr = cv2.cvtColor(arr, code) if arr.shape[2] in (3, 4) else arr
    return arr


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


def read_image(path: str | Path, sensor: str = "image") -> SensorImage:
    """Read a TIFF, PNG or JPEG at its native bit depth.

    Parameters
    ----------
    path
        The image file (the format is read from its first bytes, not its name).
    sensor
        Sensor name, used in the error reason.

    Returns
    -------
    SensorImage
        ``H x W`` or ``H x W x C`` array, dtype as stored (colour as R, G, B; a PNG's or
        JPEG's alpha channel dropped); ``encoding`` ``"srgb"`` for an 8-bit JPEG or PNG.

    Raises
    ------
    InputError
        ``missing:<sensor>`` when the file does not exist, ``unreadable:<sensor>`` when it is
        not a readable TIFF, PNG or JPEG.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"missing:{sensor}",
            f"{path}: image file not found (fix the path in captures.csv or leave the cell empty)",
        )
    fmt = image_format(path)
    if fmt is None:
        raise InputError(
            f"unreadable:{sensor}",
            f"{path}: not a readable TIFF, PNG or JPEG (its first bytes are none of them)",
        )
    try:
        arr = tifffile.imread(path) if fmt == "tiff" else _read_png_jpeg(path, fmt)
    except Exception as exc:  # the readers raise many types for corrupt files
        raise InputError(
            f"unreadable:{sensor}",
            f"{path}: not a readable {fmt.upper()} ({type(exc).__name__}: {exc})",
        ) from exc
    if arr.ndim < 2 or arr.size == 0:
        raise InputError(
            f"unreadable:{sensor}",
            f"{path}: {fmt.upper()} holds no image (shape {arr.shape}); corrupt file?",
        )
    if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[2] not in (3, 4):
        arr = np.moveaxis(arr, 0, -1)  # planar RGB -> H x W x C
    out = np.ascontiguousarray(arr).view(SensorImage)
    out.file_format = fmt
    srgb = fmt == "jpeg" or (fmt == "png" and arr.dtype == np.uint8 and not _png_is_linear(path))
    out.encoding = "srgb" if srgb else "linear"
    return out


def read_pages(path: str | Path) -> list[np.ndarray]:
    """Every page of a TIFF (a multi-band ``brf.tif`` written by :func:`write_tiff` from a
    list of arrays has one page per band; a single-page image comes back whole)."""
    with tifffile.TiffFile(path) as tif:
        if len(tif.series) == 1 and len(tif.pages) == 1:
            arr = tif.series[0].asarray()
            return [arr[0] if arr.ndim == 3 and arr.shape[0] == 1 else arr]
        return [p.asarray() for p in tif.pages]


def image_shape(path: str | Path) -> tuple[int, ...]:
    """Shape of a TIFF's first page (as stored), or of a PNG / JPEG as :func:`read_image`
    returns it (``H x W`` or ``H x W x 3``), without reading the pixels.

    Raises
    ------
    ValueError
        When the header gives no image (fewer than 2 dimensions or an empty one), as
        :func:`read_image` says of such a file; the readers' own errors for a file they
        cannot parse.
    """
    if image_format(path) in ("png", "jpeg"):
        from PIL import Image

        with Image.open(path) as im:
            w, h = im.size
            bands = len(im.getbands())
        return (h, w) if bands in (1, 2) else (h, w, 3)
    with tifffile.TiffFile(path) as tif:
        shape = tuple(tif.series[0].shape)
    if len(shape) < 2 or 0 in shape:
        raise ValueError(f"{path}: TIFF holds no image (shape {shape}); corrupt file?")
    return shape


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
        The XMP packet and the ImageDescription text of the first page, if any (TIFF).
    file_format, encoding : str
        As :class:`SensorImage` has them.
    """

    shape: tuple[int, ...]
    dtype: np.dtype
    minimum: float | None
    maximum: float | None
    xmp: str | None = None
    description: str | None = None
    file_format: str = "tiff"
    encoding: str = "linear"


def image_summary(path: str | Path) -> ImageSummary:
    """Shape, dtype, finite value range and text metadata of a TIFF's first series, or of a
    PNG / JPEG as :func:`read_image` reads it (reads its pixels once, keeps none).

    Raises
    ------
    ValueError
        When the file holds no pixels (a damaged TIFF whose data :func:`read_image` cannot
        read either); the readers' own errors for a file they cannot parse.
    """
    if image_format(path) in ("png", "jpeg"):
        img = read_image(path)
        arr = np.asarray(img)
        lo, hi = (float(arr.min()), float(arr.max())) if arr.size else (None, None)
        return ImageSummary(
            tuple(arr.shape), arr.dtype, lo, hi, file_format=img.file_format, encoding=img.encoding
        )
    with tifffile.TiffFile(path) as tif:
        arr = tif.series[0].asarray()
        tags = tif.pages[0].tags
        text = {}
        for name in ("XMP", "ImageDescription"):
            value = tags[name].value if name in tags else None
            if isinstance(value, bytes):
                value = value.decode("utf-8", "replace")
            text[name] = value if isinstance(value, str) else None
    if arr.ndim < 2 or arr.size == 0:
        raise ValueError(f"{path}: TIFF holds no image (shape {arr.shape}); corrupt file?")
    values = arr[np.isfinite(arr)] if np.issubdtype(arr.dtype, np.floating) else arr
    lo = float(values.min()) if values.size else None
    hi = float(values.max()) if values.size else None
    return ImageSummary(tuple(arr.shape), arr.dtype, lo, hi, text["XMP"], text["ImageDescription"])


def nonlinear_message(sensor: str, file_format: str) -> str:
    """Why an 8-bit JPEG / PNG image is flagged (the run's qc and validate say the same)."""
    what = "an 8-bit JPEG" if file_format == "jpeg" else "an 8-bit PNG without a linear gAMA"
    return (
        f"the {sensor} image is {what}, sRGB-encoded"
        + (" and lossy" if file_format == "jpeg" else "")
        + ": its digital numbers are not proportional to radiance, so radiometric traits "
        "(BRF and what is computed from it) from it are not physical; the colour masks undo "
        "the sRGB curve first"
    )


#: Suffix of the temporary files :func:`write_bytes` renames into place (``.<name>.*.tmp``).
TMP_SUFFIX = ".tmp"


def _atomic_target(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)


def _write_file(tmp: str, data: bytes | memoryview) -> None:
    """Write ``data`` into the temporary file ``tmp``: the one place where products, markers
    and JSON files reach the disk (a full disk raises ``OSError(ENOSPC)`` here; the tests
    make it fail so)."""
    with open(tmp, "wb") as f:
        f.write(data)


def write_bytes(path: str | Path, data: bytes | memoryview) -> Path:
    """Write a file atomically: into a temporary file of the same folder, renamed over
    ``path`` only once complete.

    An error (a full disk) leaves ``path`` as it was and removes the temporary file; a killed
    process may leave a hidden ``.<name>.*.tmp``, never a truncated ``path``.

    Parameters
    ----------
    path
        Destination (its folder is created).
    data
        The whole content.

    Raises
    ------
    OSError
        From the file system (``errno.ENOSPC`` on a full disk), after the clean-up.
    """
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        os.close(fd)
        _write_file(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_tiff(
    path: str | Path,
    data: np.ndarray | Sequence[np.ndarray],
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write a TIFF atomically (encoded in memory, then :func:`write_bytes`).

    Parameters
    ----------
    path
        Destination.
    data
        One array, or a sequence of 2-D arrays written as pages (e.g. one page per band).
    metadata
        Optional JSON-serialisable dict stored in the ImageDescription tag.
    """
    desc = json.dumps(metadata) if metadata else None
    buf = io.BytesIO()
    if isinstance(data, np.ndarray):
        rgb = data.ndim == 3 and data.shape[-1] in (3, 4)
        tifffile.imwrite(
            buf,
            data,
            description=desc,
            compression="zlib",
            photometric="rgb" if rgb else "minisblack",
        )
    else:  # one page per 2-D array, in one series (read back as C x H x W)
        stack = np.stack([np.asarray(p) for p in data])
        tifffile.imwrite(buf, stack, description=desc, compression="zlib", photometric="minisblack")
    return write_bytes(path, buf.getbuffer())


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file (UTF-8) atomically (:func:`write_bytes`)."""
    return write_bytes(path, text.encode("utf-8"))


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
        ``saturated:<sensor>``, ``nonfinite:<sensor>``, and ``nonlinear_jpeg:<sensor>`` /
        ``nonlinear_png:<sensor>`` for an sRGB-encoded :class:`SensorImage` (a warning: the
        image is used).
    """
    issues: list[tuple[str, str]] = []
    if encoding_of(image) == "srgb":
        fmt = getattr(image, "file_format", "jpeg")
        issues.append((f"nonlinear_{fmt}:{sensor}", nonlinear_message(sensor, fmt)))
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
