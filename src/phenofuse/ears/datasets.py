"""Readers of labelled ear boxes: GWHD CSV, YOLO txt, COCO json (this module reads files).

Every reader returns ``{image name: ImageLabels}`` with boxes as float64 ``(N, 4)``
``x0, y0, x1, y1`` in pixels of the image file (origin top-left).

- GWHD CSV: the GWHD 2021 competition format ``image_name,BoxesString,domain`` and the
  Kaggle-derived ``image_name,width,height,BoxesString``; ``BoxesString`` holds boxes
  ``x_min y_min x_max y_max`` separated by ``;``, ``no_box`` for an image without heads.
- YOLO: a folder of ``<stem>.txt`` files, one ``class cx cy w h`` line per box normalised
  by the image size; the image size is read from the matching image in ``image_dir``.
- COCO: ``images`` (``id``, ``file_name``, ``width``, ``height``), ``annotations``
  (``image_id``, ``bbox`` = ``x, y, w, h``, ``category_id``), ``categories``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "IMAGE_SUFFIXES",
    "ImageLabels",
    "LabelFormatError",
    "find_images",
    "image_size",
    "read_coco_json",
    "read_gwhd_csv",
    "read_labels",
    "read_yolo_labels",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


class LabelFormatError(ValueError):
    """A label file that does not follow its format; the message names the file (and row)."""

    def __init__(self, message: str, path: str | Path):
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


@dataclass(frozen=True)
class ImageLabels:
    """Labelled ear boxes of one image.

    Attributes
    ----------
    name : str
        Image file name (as in the label file).
    boxes : numpy.ndarray
        float64 ``(N, 4)`` ``x0, y0, x1, y1`` in pixels.
    width, height : int or None
        Image size in pixels when the label file gives it.
    """

    name: str
    boxes: np.ndarray
    width: int | None = None
    height: int | None = None

    @property
    def count(self) -> int:
        """Number of labelled ears."""
        return len(self.boxes)


def _parse_boxes_string(s: str, path: Path, row: int) -> np.ndarray:
    s = s.strip()
    if s in ("", "no_box"):
        return np.zeros((0, 4), np.float64)
    out = []
    for part in s.split(";"):
        vals = part.split()
        if len(vals) != 4:
            raise LabelFormatError(f"row {row}: box {part!r} needs 4 numbers", path)
        try:
            out.append([float(v) for v in vals])
        except ValueError:
            raise LabelFormatError(f"row {row}: box {part!r} is not numeric", path) from None
    b = np.asarray(out, np.float64)
    if (b[:, 2] < b[:, 0]).any() or (b[:, 3] < b[:, 1]).any():
        raise LabelFormatError(f"row {row}: a box has x_max < x_min or y_max < y_min", path)
    return b


def read_gwhd_csv(path: str | Path) -> dict[str, ImageLabels]:
    """Read a GWHD label CSV (``image_name`` and ``BoxesString`` columns).

    Parameters
    ----------
    path : str or Path
        The CSV (optional ``width`` and ``height`` columns are kept).

    Returns
    -------
    dict of str to ImageLabels

    Raises
    ------
    FileNotFoundError, LabelFormatError
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        cols = reader.fieldnames or []
        if "image_name" not in cols or "BoxesString" not in cols:
            raise LabelFormatError(f"expected columns image_name and BoxesString, got {cols}", path)
        out: dict[str, ImageLabels] = {}
        for i, row in enumerate(reader, start=2):
            name = row["image_name"]
            boxes = _parse_boxes_string(row["BoxesString"] or "", path, i)
            w = int(float(row["width"])) if row.get("width") else None
            h = int(float(row["height"])) if row.get("height") else None
            if name in out:  # the same image on several rows: boxes add up
                prev = out[name]
                boxes = np.vstack([prev.boxes, boxes])
            out[name] = ImageLabels(name, boxes, w, h)
    return out


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file, read from its header (Pillow)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f"{path}: cannot read the image size ({exc})") from exc


def find_images(folder: str | Path, suffixes: Iterable[str] = IMAGE_SUFFIXES) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    suf = {s.lower() for s in suffixes}
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in suf)


def read_yolo_labels(
    label_dir: str | Path,
    image_dir: str | Path,
    class_ids: Iterable[int] | None = None,
) -> dict[str, ImageLabels]:
    """Read YOLO txt labels (``class cx cy w h`` normalised) for the images of ``image_dir``.

    Parameters
    ----------
    label_dir : str or Path
        Folder of ``<image stem>.txt`` files; an image without a file has no ear.
    image_dir : str or Path
        The images (their sizes turn normalised boxes into pixels).
    class_ids : iterable of int, optional
        Classes kept; all when None.

    Returns
    -------
    dict of str to ImageLabels
        Keyed by image file name.

    Raises
    ------
    FileNotFoundError, LabelFormatError
    """
    label_dir = Path(label_dir)
    if not label_dir.is_dir():
        raise FileNotFoundError(f"{label_dir}: YOLO label folder not found")
    keep = None if class_ids is None else set(class_ids)
    out: dict[str, ImageLabels] = {}
    for img in find_images(image_dir):
        w, h = image_size(img)
        txt = label_dir / f"{img.stem}.txt"
        rows = []
        if txt.is_file():
            for i, line in enumerate(txt.read_text(encoding="utf-8").splitlines(), start=1):
                vals = line.split()
                if not vals:
                    continue
                if len(vals) < 5:
                    raise LabelFormatError(f"line {i}: expected class cx cy w h", txt)
                try:
                    c = int(float(vals[0]))
                    cx, cy, bw, bh = (float(v) for v in vals[1:5])
                except ValueError:
                    raise LabelFormatError(f"line {i}: not numeric: {line!r}", txt) from None
                if keep is not None and c not in keep:
                    continue
                rows.append(
                    [(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h]
                )
        boxes = np.asarray(rows, np.float64).reshape(-1, 4)
        out[img.name] = ImageLabels(img.name, boxes, w, h)
    return out


def read_coco_json(
    path: str | Path, category_ids: Iterable[int] | None = None
) -> dict[str, ImageLabels]:
    """Read COCO detection labels.

    Parameters
    ----------
    path : str or Path
        The json file.
    category_ids : iterable of int, optional
        Categories kept; all when None.

    Returns
    -------
    dict of str to ImageLabels
        Keyed by ``file_name`` (every listed image, with or without boxes).

    Raises
    ------
    FileNotFoundError, LabelFormatError
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        images = data["images"]
        anns = data.get("annotations", [])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise LabelFormatError(f"not a COCO detection file ({exc})", path) from None
    keep = None if category_ids is None else set(category_ids)
    by_id: dict[int, list] = {}
    for k, a in enumerate(anns):
        try:
            if keep is not None and a.get("category_id") not in keep:
                continue
            x, y, w, h = (float(v) for v in a["bbox"])
            by_id.setdefault(a["image_id"], []).append([x, y, x + w, y + h])
        except (KeyError, TypeError, ValueError):
            raise LabelFormatError(f"annotation {k}: needs image_id and bbox", path) from None
    out = {}
    for im in images:
        name = str(im["file_name"])
        boxes = np.asarray(by_id.get(im["id"], []), np.float64).reshape(-1, 4)
        w, h = im.get("width"), im.get("height")
        out[name] = ImageLabels(
            name, boxes, None if w is None else int(w), None if h is None else int(h)
        )
    return out


def read_labels(
    labels: str | Path, fmt: str, image_dir: str | Path | None = None
) -> dict[str, ImageLabels]:
    """Read labels in ``fmt`` (``gwhd``, ``yolo`` or ``coco``); YOLO needs ``image_dir``."""
    if fmt == "gwhd":
        return read_gwhd_csv(labels)
    if fmt == "coco":
        return read_coco_json(labels)
    if fmt == "yolo":
        if image_dir is None:
            raise ValueError("YOLO labels need the image folder for the image sizes")
        return read_yolo_labels(labels, image_dir)
    raise ValueError(f"unknown label format {fmt!r}; expected gwhd, yolo or coco")
