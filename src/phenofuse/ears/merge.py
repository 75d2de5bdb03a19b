"""Box merging: non-maximum suppression (OpenCV) and weighted boxes fusion (ensemble-boxes).

Both take and return float64 ``(N, 5)`` arrays ``x0, y0, x1, y1, score`` in image pixels,
sorted by descending score.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from ensemble_boxes import weighted_boxes_fusion

from phenofuse.params.ears import EarParams

__all__ = ["clean_boxes", "merge_boxes", "nms", "sort_boxes", "wbf"]


def sort_boxes(boxes: np.ndarray) -> np.ndarray:
    """Boxes by descending score (stable), as float64 ``(N, 5)``."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 5)
    return boxes[np.argsort(-boxes[:, 4], kind="stable")]


def clean_boxes(boxes: np.ndarray, width: float, height: float) -> np.ndarray:
    """Clip boxes to the image ``[0, width] x [0, height]`` and drop the empty or non-finite.

    Parameters
    ----------
    boxes : numpy.ndarray
        ``(N, 5)`` boxes in pixels.
    width, height : float
        Image size in pixels.

    Returns
    -------
    numpy.ndarray
        ``(M, 5)`` float64 boxes, M <= N, in the input order.
    """
    b = np.asarray(boxes, np.float64).reshape(-1, 5).copy()
    b = b[np.isfinite(b).all(axis=1)]
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0.0, float(width))
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0.0, float(height))
    keep = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
    return b[keep]


def nms(boxes: np.ndarray, iou_threshold: float, max_det: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression (``cv2.dnn.NMSBoxes``).

    A box is dropped when its IoU with a higher-scoring kept box exceeds ``iou_threshold``.

    Parameters
    ----------
    boxes : numpy.ndarray
        ``(N, 5)`` ``x0, y0, x1, y1, score`` in pixels.
    iou_threshold : float
        IoU above which the lower-scoring box is suppressed.
    max_det : int, optional
        Most boxes kept (highest scores).

    Returns
    -------
    numpy.ndarray
        ``(M, 5)`` float64 kept boxes by descending score.
    """
    b = sort_boxes(boxes)
    if len(b) == 0:
        return b
    xywh = np.column_stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]])
    rank = b[:, 4] - b[:, 4].min() + 1.0  # OpenCV needs scores above its threshold >= 0
    keep = cv2.dnn.NMSBoxes(
        xywh.tolist(), rank.tolist(), score_threshold=0.0, nms_threshold=iou_threshold
    )
    keep = np.sort(np.asarray(keep, np.int64).reshape(-1))  # b is score-sorted: keep order
    out = b[keep]
    return out[:max_det] if max_det is not None else out


def wbf(
    boxes: np.ndarray,
    width: float,
    height: float,
    iou_threshold: float = 0.55,
    conf_type: str = "avg",
    max_det: int | None = None,
) -> np.ndarray:
    """Weighted boxes fusion of one set of proposals (``ensemble_boxes``, Solovyev et al. 2021).

    Proposals are normalised by the image size, fused as one "model" (clusters of boxes with
    IoU > ``iou_threshold`` become their score-weighted mean box), and mapped back to pixels.

    Parameters
    ----------
    boxes : numpy.ndarray
        ``(N, 5)`` ``x0, y0, x1, y1, score`` in pixels.
    width, height : float
        Image size in pixels (the normalisation of ensemble-boxes).
    iou_threshold : float
        ensemble-boxes ``iou_thr``.
    conf_type : str
        ensemble-boxes ``conf_type`` (``avg``: mean score of the cluster).
    max_det : int, optional
        Most boxes kept (highest scores).

    Returns
    -------
    numpy.ndarray
        ``(M, 5)`` float64 fused boxes by descending score.
    """
    b = clean_boxes(boxes, width, height)
    if len(b) == 0:
        return b
    scale = np.array([width, height, width, height], np.float64)
    fused, scores, _ = weighted_boxes_fusion(
        [(b[:, :4] / scale).tolist()],
        [b[:, 4].tolist()],
        [[0] * len(b)],
        iou_thr=iou_threshold,
        skip_box_thr=0.0,
        conf_type=conf_type,
    )
    out = np.column_stack([np.asarray(fused, np.float64) * scale, np.asarray(scores, np.float64)])
    out = sort_boxes(out)
    return out[:max_det] if max_det is not None else out


def merge_boxes(
    boxes: np.ndarray | Sequence[np.ndarray],
    width: float,
    height: float,
    params: EarParams,
    max_det: int | None = None,
) -> np.ndarray:
    """Merge box proposals with the method of ``params.merge_method``.

    Parameters
    ----------
    boxes : numpy.ndarray or sequence of numpy.ndarray
        ``(N, 5)`` proposals in image pixels (a sequence is concatenated, e.g. one array per
        tile already mapped to the image).
    width, height : float
        Image size in pixels.
    params : EarParams
        ``merge_method`` (``wbf`` or ``nms``), ``merge_iou_threshold``, ``wbf_conf_type``.
    max_det : int, optional
        Most boxes kept.

    Returns
    -------
    numpy.ndarray
        ``(M, 5)`` float64 merged boxes by descending score.
    """
    if not isinstance(boxes, np.ndarray):
        parts = [np.asarray(p, np.float64).reshape(-1, 5) for p in boxes]
        boxes = np.concatenate(parts) if parts else np.zeros((0, 5))
    b = clean_boxes(boxes, width, height)
    if params.merge_method == "wbf":
        return wbf(b, width, height, params.merge_iou_threshold, params.wbf_conf_type, max_det)
    return nms(b, params.merge_iou_threshold, max_det)
