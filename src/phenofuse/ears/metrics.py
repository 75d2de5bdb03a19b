"""Detection and segmentation metrics (thesis Ch. V §4.1.4, §4.2.2; docs/methods/ears.md#metrics).

Boxes: a prediction is a true positive when it matches a labelled ear with IoU >= 0.5
(greedy by descending score, each label matched once, as COCOeval does); precision
``TP / (TP + FP)``, recall ``TP / (TP + FN)``, accuracy ``TP / (TP + FP + FN)`` (no true
negatives in detection), F1; AP@0.5 and mAP@0.5:0.75 (step 0.05) from pycocotools' COCOeval
(101-point interpolated precision-recall area).

Pixels: full-mask confusion counts, and the thesis' protocol of 18 fixed pixel positions per
image labelled background (1) / ear (2) / undecided (3), undecided points left out.

Undefined ratios (0 / 0) are NaN in the functions and ``None`` in the JSON-able dicts.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "COCO_IOUS",
    "POINT_BACKGROUND",
    "POINT_EAR",
    "POINT_UNDECIDED",
    "Match",
    "box_iou",
    "coco_average_precision",
    "detection_scores",
    "evaluate_predictions",
    "fixed_pixel_positions",
    "mask_pixel_metrics",
    "match_boxes",
    "match_with_ignore",
    "pixel_scores",
    "point_pixel_metrics",
]

#: IoU thresholds of mAP@0.5:0.75.
COCO_IOUS = tuple(np.round(np.arange(0.5, 0.751, 0.05), 2).tolist())
POINT_BACKGROUND, POINT_EAR, POINT_UNDECIDED = 1, 2, 3


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den else float("nan")


def _json(v):
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


def _corners(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.size == 0:
        return np.zeros((0, 4), np.float64)
    return a.reshape(-1, a.shape[-1])[:, :4]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of two box sets.

    Parameters
    ----------
    a : numpy.ndarray
        ``(N, >=4)`` boxes ``x0, y0, x1, y1`` (pixels).
    b : numpy.ndarray
        ``(M, >=4)`` boxes.

    Returns
    -------
    numpy.ndarray
        float64 ``(N, M)``; 0 where the union is empty.
    """
    a, b = _corners(a), _corners(b)
    ix = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    iy = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    ix, iy = np.clip(ix, 0, None), np.clip(iy, 0, None)
    inter = ix * iy
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


@dataclass(frozen=True)
class Match:
    """Matching of predictions to labelled boxes at one IoU threshold.

    Attributes
    ----------
    tp, fp, fn : int
        True positives, false positives, false negatives.
    pred_to_truth : numpy.ndarray
        int ``(N,)``: matched label index of each prediction (input order), -1 if none.
    """

    tp: int
    fp: int
    fn: int
    pred_to_truth: np.ndarray


def match_boxes(pred: np.ndarray, truth: np.ndarray, iou_threshold: float = 0.5) -> Match:
    """Greedy COCO-style matching of predictions to labelled boxes.

    Predictions in descending score order each take the still unmatched label of highest
    IoU, when that IoU is at least ``iou_threshold``.

    Parameters
    ----------
    pred : numpy.ndarray
        ``(N, 5)`` ``x0, y0, x1, y1, score``.
    truth : numpy.ndarray
        ``(M, >=4)`` labelled boxes.
    iou_threshold : float

    Returns
    -------
    Match
    """
    pred = np.asarray(pred, np.float64).reshape(-1, 5)
    truth = np.asarray(truth, np.float64).reshape(-1, 4) if np.size(truth) else np.zeros((0, 4))
    iou = box_iou(pred, truth)
    taken = np.zeros(len(truth), bool)
    out = np.full(len(pred), -1, np.int64)
    for i in np.argsort(-pred[:, 4], kind="stable"):
        if len(truth) == 0:
            break
        cand = np.where(taken, -1.0, iou[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold and cand[j] > 0:
            taken[j] = True
            out[i] = j
    tp = int((out >= 0).sum())
    return Match(tp, len(pred) - tp, len(truth) - tp, out)


def match_with_ignore(
    pred: np.ndarray, truth: np.ndarray, ignore: np.ndarray, iou_threshold: float = 0.5
) -> tuple[int, int, int]:
    """TP, FP, FN with ignore regions (COCO's ``iscrowd``).

    Predictions are matched to ``truth`` as in :func:`match_boxes`; an unmatched prediction
    whose IoU with an ignore box reaches ``iou_threshold`` or whose centre lies inside one
    is dropped instead of counted as a false positive. Ignore boxes never count as misses.

    Parameters
    ----------
    pred : numpy.ndarray
        ``(N, 5)`` ``x0, y0, x1, y1, score``.
    truth, ignore : numpy.ndarray
        ``(M, 4)`` and ``(K, 4)`` boxes.
    iou_threshold : float

    Returns
    -------
    tp, fp, fn : int
    """
    pred = np.asarray(pred, np.float64).reshape(-1, 5)
    m = match_boxes(pred, truth, iou_threshold)
    fp_idx = np.flatnonzero(m.pred_to_truth < 0)
    fp = len(fp_idx)
    ignore = np.asarray(ignore, np.float64).reshape(-1, 4)
    if fp and len(ignore):
        p = pred[fp_idx]
        iou = box_iou(p, ignore).max(axis=1)
        cx, cy = (p[:, 0] + p[:, 2]) / 2, (p[:, 1] + p[:, 3]) / 2
        inside = (
            (cx[:, None] >= ignore[None, :, 0])
            & (cx[:, None] <= ignore[None, :, 2])
            & (cy[:, None] >= ignore[None, :, 1])
            & (cy[:, None] <= ignore[None, :, 3])
        ).any(axis=1)
        fp -= int(((iou >= iou_threshold) | inside).sum())
    return m.tp, fp, m.fn


def detection_scores(tp: int, fp: int, fn: int) -> dict[str, float]:
    """Precision, recall, accuracy = TP / (TP + FP + FN), F1 (NaN when undefined)."""
    p, r = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
    return {
        "precision": p,
        "recall": r,
        "accuracy": _ratio(tp, tp + fp + fn),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
    }


def _coco_datasets(
    preds: Mapping[str, np.ndarray], truths: Mapping[str, np.ndarray]
) -> tuple[dict, dict, dict[str, int]]:
    names = sorted(set(truths) | set(preds))
    ids = {n: i + 1 for i, n in enumerate(names)}
    images = [{"id": ids[n]} for n in names]
    cats = [{"id": 1, "name": "ear"}]
    gt, dt = [], []
    for n in names:
        for b in np.asarray(truths.get(n, np.zeros((0, 4))), np.float64).reshape(-1, 4):
            w, h = b[2] - b[0], b[3] - b[1]
            gt.append(
                {
                    "id": len(gt) + 1,
                    "image_id": ids[n],
                    "category_id": 1,
                    "bbox": [b[0], b[1], w, h],
                    "area": w * h,
                    "iscrowd": 0,
                }
            )
        for b in np.asarray(preds.get(n, np.zeros((0, 5))), np.float64).reshape(-1, 5):
            w, h = b[2] - b[0], b[3] - b[1]
            dt.append(
                {
                    "id": len(dt) + 1,
                    "image_id": ids[n],
                    "category_id": 1,
                    "bbox": [b[0], b[1], w, h],
                    "area": w * h,
                    "score": b[4],
                    "iscrowd": 0,
                }
            )
    return (
        {"images": images, "annotations": gt, "categories": cats},
        {"images": images, "annotations": dt, "categories": cats},
        ids,
    )


def coco_average_precision(
    preds: Mapping[str, np.ndarray],
    truths: Mapping[str, np.ndarray],
    iou_thresholds: tuple[float, ...] = COCO_IOUS,
    max_det: int = 10000,
    per_image: bool = False,
) -> dict:
    """Average precision per IoU threshold with pycocotools' COCOeval (one class, all sizes).

    Parameters
    ----------
    preds : mapping of str to numpy.ndarray
        Image name → ``(N, 5)`` predictions ``x0, y0, x1, y1, score`` (pixels).
    truths : mapping of str to numpy.ndarray
        Image name → ``(M, 4)`` labelled boxes.
    iou_thresholds : tuple of float
        IoU thresholds (default 0.50, 0.55, ..., 0.75).
    max_det : int
        Most predictions per image considered (highest scores).
    per_image : bool
        Also compute the APs of each image alone.

    Returns
    -------
    dict
        ``{"ap": {iou: AP}, "ap50": AP@0.5, "map": mean over thresholds}`` and, with
        ``per_image``, ``"images": {name: same keys}``; AP is NaN when there is no label.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt_d, dt_d, ids = _coco_datasets(preds, truths)
    with contextlib.redirect_stdout(io.StringIO()):
        gt, dt = COCO(), COCO()
        gt.dataset, dt.dataset = gt_d, dt_d
        gt.createIndex()
        dt.createIndex()

    def run(img_ids: list[int]) -> dict:
        ev = COCOeval(gt, dt, "bbox")
        ev.params.imgIds = img_ids
        ev.params.iouThrs = np.asarray(iou_thresholds, np.float64)
        ev.params.maxDets = [int(max_det)]
        ev.params.areaRng = [[0.0, 1e12]]
        ev.params.areaRngLbl = ["all"]
        with contextlib.redirect_stdout(io.StringIO()):
            ev.evaluate()
            ev.accumulate()
        prec = ev.eval["precision"][:, :, 0, 0, 0]  # T x R
        aps = {}
        for t, thr in enumerate(iou_thresholds):
            p = prec[t]
            aps[float(thr)] = float(p[p > -1].mean()) if (p > -1).any() else float("nan")
        vals = np.array(list(aps.values()))
        ap50 = aps.get(0.5, float("nan"))
        return {"ap": aps, "ap50": ap50, "map": float(vals.mean()) if vals.size else np.nan}

    res = run(sorted(ids.values()))
    if per_image:
        res["images"] = {n: run([i]) for n, i in ids.items()}
    return res


def evaluate_predictions(
    preds: Mapping[str, np.ndarray],
    truths: Mapping[str, np.ndarray],
    iou_threshold: float = 0.5,
    iou_thresholds: tuple[float, ...] = COCO_IOUS,
    max_det: int = 10000,
) -> dict:
    """All detection metrics, per image and overall, as a JSON-able dict.

    Parameters
    ----------
    preds, truths : mapping of str to numpy.ndarray
        Image name → predictions ``(N, 5)`` / labels ``(M, 4)`` in pixels. An image missing
        from ``preds`` has no prediction; one missing from ``truths`` has no ear.
    iou_threshold : float
        IoU of the TP / FP / FN counts (0.5).
    iou_thresholds : tuple of float
        Thresholds of the mAP (0.5:0.75:0.05).
    max_det : int
        Most predictions per image in the APs.

    Returns
    -------
    dict
        ``{"overall": {...}, "images": {name: {...}}, "iou_threshold": ..., "map_ious": [...]}``;
        each entry holds ``n_truth, n_pred, tp, fp, fn, precision, recall, accuracy, f1,
        ap50, map50_75``; undefined values are None.
    """
    names = sorted(set(truths) | set(preds))
    ap = coco_average_precision(preds, truths, iou_thresholds, max_det, per_image=True)
    images = {}
    tot = np.zeros(3, np.int64)
    n_t = n_p = 0
    for n in names:
        p = np.asarray(preds.get(n, np.zeros((0, 5))), np.float64).reshape(-1, 5)
        t = np.asarray(truths.get(n, np.zeros((0, 4))), np.float64).reshape(-1, 4)
        m = match_boxes(p, t, iou_threshold)
        tot += (m.tp, m.fp, m.fn)
        n_t, n_p = n_t + len(t), n_p + len(p)
        images[n] = {
            "n_truth": len(t),
            "n_pred": len(p),
            "tp": m.tp,
            "fp": m.fp,
            "fn": m.fn,
            **detection_scores(m.tp, m.fp, m.fn),
            "ap50": ap["images"][n]["ap50"],
            "map50_75": ap["images"][n]["map"],
        }
    overall = {
        "n_images": len(names),
        "n_truth": n_t,
        "n_pred": n_p,
        "tp": int(tot[0]),
        "fp": int(tot[1]),
        "fn": int(tot[2]),
        **detection_scores(*tot.tolist()),
        "ap50": ap["ap50"],
        "map50_75": ap["map"],
    }
    return _json(
        {
            "iou_threshold": iou_threshold,
            "map_ious": list(iou_thresholds),
            "overall": overall,
            "images": images,
        }
    )


# -------------------------------------------------------------------------------------
# Pixels
# -------------------------------------------------------------------------------------


def pixel_scores(tp: int, fp: int, fn: int, tn: int) -> dict[str, float]:
    """Pixel precision, recall, accuracy ``(TP + TN) / all``, F1 and IoU (NaN if undefined)."""
    return {
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, tp + fn),
        "accuracy": _ratio(tp + tn, tp + fp + fn + tn),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "iou": _ratio(tp, tp + fp + fn),
    }


def mask_pixel_metrics(
    pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None
) -> dict[str, float]:
    """Confusion counts and scores of a predicted ear mask against a labelled one.

    Parameters
    ----------
    pred, truth : numpy.ndarray
        bool H x W ear masks.
    valid : numpy.ndarray, optional
        bool H x W pixels to score (e.g. without undecided borders); all when None.

    Returns
    -------
    dict
        ``tp, fp, fn, tn`` (pixel counts) and :func:`pixel_scores`.
    """
    p, t = np.asarray(pred, bool), np.asarray(truth, bool)
    if p.shape != t.shape:
        raise ValueError(f"mask shapes differ: {p.shape} vs {t.shape}")
    v = np.ones(p.shape, bool) if valid is None else np.asarray(valid, bool)
    tp = int((p & t & v).sum())
    fp = int((p & ~t & v).sum())
    fn = int((~p & t & v).sum())
    tn = int((~p & ~t & v).sum())
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn, **pixel_scores(tp, fp, fn, tn)}


def fixed_pixel_positions(shape: tuple[int, ...], rows: int = 3, cols: int = 6) -> np.ndarray:
    """Fixed pixel positions of the point protocol: cell centres of a ``rows x cols`` grid.

    The thesis annotated 18 pixels "at fixed coordinates" in each image without listing
    them; this default puts them at the centres of a 3 x 6 grid over the image.

    Returns
    -------
    numpy.ndarray
        int ``(rows * cols, 2)`` ``(row, column)`` pixel indices.
    """
    h, w = int(shape[0]), int(shape[1])
    ys = ((np.arange(rows) + 0.5) * h / rows).astype(int)
    xs = ((np.arange(cols) + 0.5) * w / cols).astype(int)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.column_stack([yy.ravel(), xx.ravel()])


def point_pixel_metrics(
    pred: np.ndarray | list[np.ndarray],
    points: np.ndarray | list[np.ndarray],
    labels: np.ndarray | list[np.ndarray],
) -> dict[str, float]:
    """Point-protocol segmentation scores (thesis: 18 fixed pixels per image).

    Parameters
    ----------
    pred : numpy.ndarray or list of numpy.ndarray
        bool H x W predicted ear mask(s), one per image.
    points : numpy.ndarray or list of numpy.ndarray
        int ``(K, 2)`` ``(row, column)`` positions, per image.
    labels : numpy.ndarray or list of numpy.ndarray
        int ``(K,)`` operator classes: 1 background, 2 ear, 3 undecided (left out).

    Returns
    -------
    dict
        ``tp, fp, fn, tn, n_undecided`` summed over the images and :func:`pixel_scores`.
    """
    if isinstance(pred, np.ndarray) and pred.ndim == 2:
        pred, points, labels = [pred], [points], [labels]
    tp = fp = fn = tn = und = 0
    for m, pts, lab in zip(pred, points, labels, strict=True):
        m = np.asarray(m, bool)
        pts = np.asarray(pts, np.int64).reshape(-1, 2)
        lab = np.asarray(lab, np.int64).reshape(-1)
        if len(pts) != len(lab):
            raise ValueError(f"{len(pts)} points but {len(lab)} labels")
        if not np.isin(lab, (POINT_BACKGROUND, POINT_EAR, POINT_UNDECIDED)).all():
            raise ValueError("point labels must be 1 (background), 2 (ear) or 3 (undecided)")
        hit = m[pts[:, 0], pts[:, 1]]
        ear, bg = lab == POINT_EAR, lab == POINT_BACKGROUND
        tp += int((hit & ear).sum())
        fp += int((hit & bg).sum())
        fn += int((~hit & ear).sum())
        tn += int((~hit & bg).sum())
        und += int((lab == POINT_UNDECIDED).sum())
    return {
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "tn": tn,
        "n_undecided": und,
        **pixel_scores(tp, fp, fn, tn),
    }
