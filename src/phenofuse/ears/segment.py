"""Ear masks inside detected boxes, and the rejection of masks that are not ears.

The thesis used DeepMAC (no training) and saw it sometimes pick a leaf instead of the ear in
a box (Fig. 20), asking for "criteria to exclude the wrong bounding box segmentations". Here
each box is segmented on its own by

- ``model``: the detector's ear probability (a map over the whole image, see
  :meth:`~phenofuse.ears.detector.EarDetector.propose_with_mask`) at or above
  ``mask_threshold`` inside the box, holes filled; every part is kept (a neighbouring ear's
  pixels in the box are ear pixels too);
- ``grabcut``: ``cv2.grabCut`` initialised with the box as probable foreground and a margin
  around it (inside the box's tile) as sure background, so the colour models are learnt from
  the ear and its surroundings; the other detected boxes in that margin are probable
  foreground (in a dense canopy the margin holds neighbouring ears, which would otherwise
  teach the background model the ear colours); the context is shrunk to
  ``grabcut_max_side`` pixels for speed; boxes without surroundings (an image-filling box)
  fall back to Otsu;
- ``otsu``: an Otsu threshold on one channel over the box pixels, the ear being the side
  that holds the box centre;

then (Otsu and GrabCut) the largest connected part is kept and its holes filled. A mask is
rejected when it

- fills less than ``min_fill`` or more than ``max_fill`` of the box (a speck; or the whole
  box, no contrast),
- is thin: the minor axis of its equivalent ellipse is below ``min_thickness`` x the shorter
  box side (a leaf strip crossing the box),
- covers more than ``max_border_fraction`` of the box perimeter (it runs out of the box on
  every side: background, not an object the box was drawn around); box sides on a tile
  junction or the image edge do not count, the ear being cut there,
- has its centroid farther than ``max_centroid_offset`` x the half-diagonal from the box
  centre (it picked something beside the ear).

The model's masks face only the fill rules: a model trained on ear masks does not take a
leaf for the ear the way a class-agnostic method does, and on the validation tiles the shape
rules cut its pixel mask F1 from 0.71 to 0.68 without raising its precision (0.70).

A rejected box keeps its detection (it still counts) but adds no ear pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from phenofuse.params.ears import EarParams

__all__ = [
    "BoxMask",
    "MaskQuality",
    "box_pixels",
    "mask_quality",
    "otsu_channel",
    "rejection_reason",
    "segment_box",
    "segment_boxes",
]


@dataclass(frozen=True)
class MaskQuality:
    """Shape measures of one box's mask (see the module docstring).

    Attributes
    ----------
    fill : float
        Mask pixels / box pixels.
    thickness : float
        Minor axis of the mask's equivalent ellipse / shorter box side.
    border_fraction : float
        Share of the box perimeter pixels that are mask.
    centroid_offset : float
        Distance from the mask centroid to the box centre / half-diagonal of the box.
    """

    fill: float
    thickness: float
    border_fraction: float
    centroid_offset: float


@dataclass(frozen=True)
class BoxMask:
    """The mask of one box.

    Attributes
    ----------
    x0, y0 : int
        Image pixel of ``mask[0, 0]``.
    mask : numpy.ndarray
        bool h x w, the box's integer pixel extent.
    quality : MaskQuality
    reason : str
        ``""`` when accepted, else why it was rejected (``fill_low``, ``fill_high``,
        ``thin``, ``border``, ``off_centre``, ``empty``).
    """

    x0: int
    y0: int
    mask: np.ndarray
    quality: MaskQuality
    reason: str

    @property
    def accepted(self) -> bool:
        """Whether the mask is kept as an ear."""
        return self.reason == ""


def box_pixels(
    box: np.ndarray, region: tuple[int, int, int, int] | None = None
) -> tuple[int, int, int, int]:
    """Integer pixel extent ``(x0, y0, x1, y1)`` (end exclusive) of a box, inside ``region``.

    Pixels whose centre lies in the box belong to it (at least one pixel per axis).
    """
    x0, y0, x1, y1 = (float(v) for v in box[:4])
    px0, py0 = int(np.floor(x0 + 0.5)), int(np.floor(y0 + 0.5))
    px1, py1 = int(np.floor(x1 + 0.5)), int(np.floor(y1 + 0.5))
    px1, py1 = max(px1, px0 + 1), max(py1, py0 + 1)
    if region is not None:
        rx0, ry0, rx1, ry1 = region
        px0, py0 = min(max(px0, rx0), rx1 - 1), min(max(py0, ry0), ry1 - 1)
        px1, py1 = max(min(px1, rx1), px0 + 1), max(min(py1, ry1), py0 + 1)
    return px0, py0, px1, py1


def otsu_channel(rgb: np.ndarray, channel: str) -> np.ndarray:
    """One uint8 channel of an RGB uint8 image for the Otsu segmentation.

    ``lab_l`` / ``lab_b``: CIELAB lightness / yellowness (OpenCV 8-bit scaling); ``gray``:
    luma; ``exg_inv``: ``-(2g - r - b)`` mapped linearly from [-510, 510] to [0, 255] (high
    where the pixel is less green than grey).
    """
    if channel in ("lab_l", "lab_b"):
        lab = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2LAB)
        return np.ascontiguousarray(lab[..., 0 if channel == "lab_l" else 2])
    if channel == "gray":
        return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    if channel == "exg_inv":
        f = rgb.astype(np.int32)
        exg = 2 * f[..., 1] - f[..., 0] - f[..., 2]
        return np.round((510 - exg) * (255.0 / 1020.0)).astype(np.uint8)
    raise ValueError(f"unknown channel {channel!r}")


def _largest_component(mask: np.ndarray, connectivity: int) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=8 if connectivity == 2 else 4
    )
    if n <= 2:
        return mask
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == k


def mask_quality(
    mask: np.ndarray, cut_sides: tuple[bool, bool, bool, bool] = (False,) * 4
) -> MaskQuality:
    """Shape measures of a mask cropped to its box (``mask`` is the box's pixel extent).

    Parameters
    ----------
    mask : numpy.ndarray
        bool h x w mask over the box's pixels.
    cut_sides : tuple of bool
        Left, top, right, bottom box sides lying on a tile junction or the image edge: the
        ear is cut there, so mask pixels on them do not count in ``border_fraction``.
    """
    h, w = mask.shape
    area = int(mask.sum())
    if area == 0:
        return MaskQuality(0.0, 0.0, 0.0, float("inf"))
    ys, xs = np.nonzero(mask)
    cx, cy = xs.mean(), ys.mean()
    # Equivalent ellipse (same second moments; a pixel is a unit square: +1/12 variance).
    cov = np.cov(np.vstack([xs, ys]), bias=True) + np.eye(2) / 12.0
    minor = 4.0 * np.sqrt(max(float(np.linalg.eigvalsh(cov)[0]), 0.0))
    ring = np.zeros((h, w), bool)
    left, top, right, bottom = cut_sides
    if not left:
        ring[:, 0] = True
    if not top:
        ring[0, :] = True
    if not right:
        ring[:, -1] = True
    if not bottom:
        ring[-1, :] = True
    half_diag = 0.5 * np.hypot(w, h)
    offset = np.hypot(cx - (w - 1) / 2.0, cy - (h - 1) / 2.0) / half_diag
    return MaskQuality(
        fill=area / (h * w),
        thickness=float(minor / min(h, w)),
        border_fraction=float(mask[ring].mean()) if ring.any() else 0.0,
        centroid_offset=float(offset),
    )


def rejection_reason(q: MaskQuality, params: EarParams, learned: bool = False) -> str:
    """Why a mask with quality ``q`` is not an ear (``""`` when it is accepted).

    ``learned``: the mask is the model's ear probability, which does not pick a leaf the way
    a class-agnostic mask does (thesis Fig. 20), so only the fill rules apply to it (a box
    the model sees almost no ear in); the shape rules are for Otsu and GrabCut masks.
    """
    if q.fill == 0:
        return "empty"
    if q.fill < params.min_fill:
        return "fill_low"
    if learned:
        return ""
    if q.fill > params.max_fill:
        return "fill_high"
    if q.thickness < params.min_thickness:
        return "thin"
    if q.border_fraction > params.max_border_fraction:
        return "border"
    if q.centroid_offset > params.max_centroid_offset:
        return "off_centre"
    return ""


def _otsu_in_box(channel: np.ndarray, inner: tuple[int, int, int, int]) -> np.ndarray:
    bx0, by0, bx1, by1 = inner
    vals = channel[by0:by1, bx0:bx1]
    if vals.size < 2 or int(vals.max()) == int(vals.min()):
        return np.ones(vals.shape, bool)
    t, _ = cv2.threshold(vals.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    above = vals > t
    h, w = vals.shape
    centre = above[h // 3 : max(h // 3 + 1, 2 * h // 3), w // 3 : max(w // 3 + 1, 2 * w // 3)]
    return above if centre.mean() >= 0.5 else ~above


def segment_box(
    rgb: np.ndarray,
    box: np.ndarray,
    params: EarParams,
    region: tuple[int, int, int, int] | None = None,
    others: np.ndarray | None = None,
    prob: np.ndarray | None = None,
) -> BoxMask:
    """Mask of the ear inside one box.

    Parameters
    ----------
    rgb : numpy.ndarray
        uint8 H x W x 3 RGB image.
    box : numpy.ndarray
        ``x0, y0, x1, y1[, score]`` in image pixels.
    params : EarParams
        ``segment_method``, ``segment_channel``, ``grabcut_iterations``, ``grabcut_margin``,
        ``keep_largest_component``, ``connectivity`` and the rejection thresholds.
    region : tuple of int, optional
        ``(x0, y0, x1, y1)`` the mask and its context must stay in (the box's tile); the
        whole image when None.
    others : numpy.ndarray, optional
        ``(M, >=4)`` other detected boxes (image pixels): probable foreground in GrabCut's
        context.
    prob : numpy.ndarray, optional
        float H x W ear probability of the image (the detector's mask output). Given, the
        mask is ``prob >= mask_threshold`` in the box whatever ``segment_method`` says (the
        caller resolves the method, see :func:`segment_boxes`).

    Returns
    -------
    BoxMask
    """
    h_img, w_img = rgb.shape[:2]
    if region is None:
        region = (0, 0, w_img, h_img)
    bx0, by0, bx1, by1 = box_pixels(box, region)
    bw, bh = bx1 - bx0, by1 - by0
    mx = int(np.ceil(params.grabcut_margin * bw))
    my = int(np.ceil(params.grabcut_margin * bh))
    cx0, cy0 = max(region[0], bx0 - mx), max(region[1], by0 - my)
    cx1, cy1 = min(region[2], bx1 + mx), min(region[3], by1 + my)
    crop = np.ascontiguousarray(rgb[cy0:cy1, cx0:cx1])
    inner = (bx0 - cx0, by0 - cy0, bx1 - cx0, by1 - cy0)
    n_context = crop.shape[0] * crop.shape[1] - bw * bh
    use_grabcut = (
        prob is None and params.segment_method == "grabcut" and n_context >= 16 and min(bw, bh) >= 2
    )
    if prob is not None:
        mask = np.asarray(prob[by0:by1, bx0:bx1]) >= params.mask_threshold
    elif use_grabcut:
        gc = np.full(crop.shape[:2], cv2.GC_BGD, np.uint8)
        if others is not None and len(others):
            for ob in np.asarray(others, np.float64).reshape(len(others), -1):
                ox0, oy0, ox1, oy1 = box_pixels(ob, (cx0, cy0, cx1, cy1))
                if ox1 > ox0 and oy1 > oy0:
                    gc[oy0 - cy0 : oy1 - cy0, ox0 - cx0 : ox1 - cx0] = cv2.GC_PR_FGD
        gc[inner[1] : inner[3], inner[0] : inner[2]] = cv2.GC_PR_FGD
        ch, cw = crop.shape[:2]
        f = min(1.0, params.grabcut_max_side / max(ch, cw))
        small, gc_small = crop, gc
        if f < 1.0:
            size = (max(2, round(cw * f)), max(2, round(ch * f)))
            small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
            gc_small = cv2.resize(gc, size, interpolation=cv2.INTER_NEAREST)
        bgd = np.zeros((1, 65), np.float64)
        fgd = np.zeros((1, 65), np.float64)
        try:
            if not (gc_small == cv2.GC_BGD).any():
                raise cv2.error("no background left")
            # GrabCut's GMM initialisation (k-means) draws from OpenCV's per-thread RNG, whose
            # state depends on every earlier call in the process: seed it so a box's mask
            # depends on the box alone (a resumed run then gives the same traits).
            cv2.setRNGSeed(0)
            cv2.grabCut(
                small, gc_small, None, bgd, fgd, params.grabcut_iterations, cv2.GC_INIT_WITH_MASK
            )
            fg = ((gc_small == cv2.GC_FGD) | (gc_small == cv2.GC_PR_FGD)).astype(np.uint8)
            if f < 1.0:
                fg = cv2.resize(fg, (cw, ch), interpolation=cv2.INTER_NEAREST)
            mask = fg[inner[1] : inner[3], inner[0] : inner[2]] > 0
        except cv2.error:  # degenerate colour statistics (e.g. a flat crop)
            use_grabcut = False
    if prob is None and not use_grabcut:
        mask = _otsu_in_box(otsu_channel(crop, params.segment_channel), inner)
    mask = np.ascontiguousarray(mask, dtype=bool)
    if mask.any():
        if params.keep_largest_component and prob is None:
            mask = _largest_component(mask, params.connectivity)
        mask = ndimage.binary_fill_holes(mask)
    cut = (bx0 <= region[0], by0 <= region[1], bx1 >= region[2], by1 >= region[3])
    q = mask_quality(mask, cut)
    return BoxMask(bx0, by0, mask, q, rejection_reason(q, params, learned=prob is not None))


def segment_boxes(
    rgb: np.ndarray,
    boxes: np.ndarray,
    params: EarParams,
    regions: list[tuple[int, int, int, int]] | None = None,
    prob: np.ndarray | None = None,
) -> list[BoxMask]:
    """:func:`segment_box` for every row of ``boxes`` (``regions[i]`` for box ``i``; the other
    boxes near each one are its probable-foreground neighbours).

    ``prob`` (the detector's H x W ear probability) is used when ``segment_method`` is
    ``model`` or ``auto``; ``model`` without it raises ValueError, ``auto`` falls back to Otsu.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 5)
    method = params.segment_method
    if method == "model" and prob is None:
        raise ValueError(
            "[ears] segment_method = 'model' needs a detector with an ear-mask output "
            "(the bundled model has one); set segment_method = 'auto' or 'otsu'"
        )
    if method not in ("model", "auto"):
        prob = None
    out = []
    m = params.grabcut_margin
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    ctx = np.column_stack(
        [boxes[:, 0] - m * w, boxes[:, 1] - m * h, boxes[:, 2] + m * w, boxes[:, 3] + m * h]
    )
    for i, b in enumerate(boxes):
        near = (
            (boxes[:, 0] < ctx[i, 2])
            & (boxes[:, 2] > ctx[i, 0])
            & (boxes[:, 1] < ctx[i, 3])
            & (boxes[:, 3] > ctx[i, 1])
        )
        near[i] = False
        region = None if regions is None else regions[i]
        out.append(segment_box(rgb, b, params, region, boxes[near], prob))
    return out
