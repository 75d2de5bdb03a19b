"""File-level entry points for the CLI: ``phenofuse ears detect`` and ``phenofuse ears evaluate``.

These read image and label files (the stage functions they call stay pure) and return
JSON-able dicts; printing and writing are the CLI's business.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from phenofuse.ears.count import detect_ears, ears_capture, to_uint8
from phenofuse.ears.datasets import find_images, read_labels
from phenofuse.ears.detector import EarDetector, EarImageError
from phenofuse.ears.metrics import evaluate_predictions
from phenofuse.params.ears import EarParams

__all__ = ["detect_images", "evaluate_folder", "read_rgb"]


def read_rgb(path: str | Path, bit_depth: int | None = None) -> np.ndarray:
    """Read an image file as uint8 RGB H x W x 3.

    Grey images are repeated on three channels, an alpha channel is dropped, 16-bit files
    are scaled by ``bit_depth`` (guessed from the maximum when None, see
    :func:`phenofuse.ears.to_uint8`).

    Raises
    ------
    EarImageError
        Missing, empty or undecodable file (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise EarImageError("image file not found", path)
    data = np.fromfile(path, np.uint8)
    if data.size == 0:
        raise EarImageError("empty image file", path)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise EarImageError("not a readable image (corrupt or unknown format)", path)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise EarImageError(f"unexpected channel count {img.shape[2]}", path)
    try:
        out, _ = to_uint8(img, bit_depth)
    except EarImageError as exc:
        raise EarImageError(str(exc), path) from exc
    return out


def detect_images(
    paths: Iterable[str | Path],
    detector: EarDetector,
    params: EarParams,
    segment: bool = False,
) -> dict[str, dict]:
    """Ear boxes of image files.

    Parameters
    ----------
    paths : iterable of str or Path
        Image files.
    detector : EarDetector
    params : EarParams
        Tiling and merging parameters (:func:`phenofuse.ears.detect_ears`); with ``tiling =
        "auto"`` the tiles come from each image's size and ``tiling_ground_sampling_mm``
        (:func:`phenofuse.ears.tiling.plan_tiling`).
    segment : bool
        Also segment the boxes and give the junction-corrected count
        (:func:`phenofuse.ears.ears_capture`, density from the default distance).

    Returns
    -------
    dict
        ``{str(path): {"boxes": [[x0, y0, x1, y1, score], ...], "count": N, "tiling":
        {...}}}`` (pixels of the file; ``tiling`` is :meth:`TilingPlan.summary`, with a
        ``warning`` when a forced tiling is mis-scaled), with ``"corrected_count"`` and
        ``"masks_rejected"`` when ``segment``.

    Raises
    ------
    EarImageError
        An unreadable image (named in the message); nothing is returned for the others.
    """
    out: dict[str, dict] = {}
    for p in paths:
        img = read_rgb(p)
        if segment:
            res = ears_capture(img, detector, params, None, hfov_deg=90.0, vfov_deg=90.0)
            boxes, plan = res.boxes, res.tiling
            entry = {
                "corrected_count": int(res.corrected_count),
                "masks_rejected": int((~res.accepted).sum()),
            }
        else:
            det = detect_ears(img, detector, params)
            boxes, plan = det.boxes, det.plan
            entry = {}
        out[str(p)] = {
            "boxes": [[float(v) for v in b] for b in boxes],
            "count": len(boxes),
            "tiling": plan.summary(),
            **entry,
        }
    return out


def evaluate_folder(
    images: str | Path,
    labels: str | Path,
    fmt: str,
    detector: EarDetector,
    params: EarParams,
    iou_threshold: float = 0.5,
) -> dict:
    """Detection metrics of a detector on a labelled image folder.

    Parameters
    ----------
    images : str or Path
        Folder of the images.
    labels : str or Path
        Label file (``gwhd`` CSV, ``coco`` json) or folder (``yolo``).
    fmt : {"gwhd", "yolo", "coco"}
    detector : EarDetector
    params : EarParams
        Tiling / merging used on each image (the default ``tiling = "auto"`` chooses the
        tiles from each image's size and ``tiling_ground_sampling_mm``).
    iou_threshold : float
        IoU of the TP / FP / FN counts.

    Returns
    -------
    dict
        :func:`phenofuse.ears.metrics.evaluate_predictions` plus ``"labels"``, ``"format"``,
        ``"images_dir"``, ``"missing_images"`` (labelled names without a file), ``"tiling"``
        (per image, :meth:`TilingPlan.summary`) and ``"warnings"`` (the distinct mis-scaled
        tiling warnings).

    Raises
    ------
    EarImageError
        An unreadable image.
    """
    images = Path(images)
    truth_sets = read_labels(labels, fmt, images)
    files = {p.name: p for p in find_images(images)}
    truths, preds, missing, tilings = {}, {}, [], {}
    for name, lab in sorted(truth_sets.items()):
        path = files.get(name) or files.get(Path(name).name)
        if path is None:
            missing.append(name)
            continue
        truths[name] = lab.boxes
        det = detect_ears(read_rgb(path), detector, params)
        preds[name] = det.boxes
        tilings[name] = det.plan.summary()
    res = evaluate_predictions(preds, truths, iou_threshold, max_det=params.max_det * 64)
    warnings = list(dict.fromkeys(t["warning"] for t in tilings.values() if t["warning"]))
    res.update(
        {
            "labels": str(labels),
            "format": fmt,
            "images_dir": str(images),
            "missing_images": missing,
            "tiling": tilings,
            "warnings": warnings,
        }
    )
    return res
