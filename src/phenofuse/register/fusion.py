"""Common zone and fused products (docs/methods/registration.md#fusion, thesis Ch. VI §5.4-5.5)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def largest_rectangle(mask: np.ndarray, cell_px: int = 4) -> tuple[int, int, int, int]:
    """Largest axis-aligned rectangle fully inside a boolean mask.

    The mask is min-pooled on ``cell_px`` cells (a cell counts only when all its pixels are
    inside), so the result is exact to ``cell_px`` and always inside the mask.

    Returns
    -------
    tuple[int, int, int, int]
        ``(x0, y0, x1, y1)`` in px, half-open (``mask[y0:y1, x0:x1]`` is all True);
        ``(0, 0, 0, 0)`` for an empty mask.
    """
    h, w = mask.shape
    hc, wc = h // cell_px, w // cell_px
    if hc == 0 or wc == 0:
        return (0, 0, 0, 0)
    cells = mask[: hc * cell_px, : wc * cell_px].reshape(hc, cell_px, wc, cell_px).all(axis=(1, 3))
    heights = np.zeros(wc, dtype=np.int64)
    best = (0, 0, 0, 0, 0)  # area, x0, y0, x1, y1 in cells
    for row in range(hc):
        heights = np.where(cells[row], heights + 1, 0)
        stack: list[int] = []
        for i in range(wc + 1):
            cur = heights[i] if i < wc else 0
            while stack and heights[stack[-1]] >= cur:
                top = stack.pop()
                hgt = heights[top]
                left = stack[-1] + 1 if stack else 0
                area = hgt * (i - left)
                if area > best[0]:
                    best = (area, left, row - hgt + 1, i, row + 1)
            stack.append(i)
    _, x0, y0, x1, y1 = best
    return (x0 * cell_px, y0 * cell_px, x1 * cell_px, y1 * cell_px)


def common_zone(in_view: list[np.ndarray], cell_px: int = 4) -> tuple[int, int, int, int]:
    """Crop ``(x0, y0, x1, y1)`` (px, half-open) seen by every aligned camera."""
    if not in_view:
        raise ValueError("no view mask")
    inter = np.logical_and.reduce([np.asarray(v, bool) for v in in_view])
    return largest_rectangle(inter, cell_px)


def erode(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Erosion of a boolean mask by a disk of ``radius_px`` (0 = unchanged)."""
    if radius_px <= 0:
        return mask.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1,) * 2)
    return cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0


def local_mean(image: np.ndarray, weights: np.ndarray, window_px: int) -> np.ndarray:
    """Weighted box mean of an image over a ``window_px`` window (weights = valid plant pixels).

    Returns float32 (H x W (x C)), NaN where the window holds no weight.
    """
    x = np.asarray(image, np.float32)
    w = np.asarray(weights, np.float32)
    if window_px <= 1:
        out = x.copy()
        out[w <= 0] = np.nan
        return out
    if x.ndim == 3:
        return np.stack([local_mean(x[..., c], weights, window_px) for c in range(x.shape[2])], -1)
    xv = np.where(np.isfinite(x) & (w > 0), x, 0.0).astype(np.float32)
    wv = np.where(np.isfinite(x), w, 0.0).astype(np.float32)
    num = cv2.boxFilter(
        xv * wv, -1, (window_px, window_px), normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    den = cv2.boxFilter(
        wv, -1, (window_px, window_px), normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den <= 1e-6] = np.nan
    return out.astype(np.float32)


@dataclass
class FusedProducts:
    """Fused products of a capture, cropped to the common zone.

    Attributes
    ----------
    crop : tuple[int, int, int, int]
        ``(x0, y0, x1, y1)`` in master px.
    plant_mask : numpy.ndarray
        Common plant mask: master plant pixels that have a value in every aligned slave,
        eroded by ``erosion_px`` (bool, cropped).
    intensities : dict[str, numpy.ndarray]
        Per camera (master included), float32 locally averaged intensities (window mean over
        plant pixels), NaN outside the common plant mask (cropped).
    erosion_px, window_px : int
        Settings used.
    """

    crop: tuple[int, int, int, int]
    plant_mask: np.ndarray
    intensities: dict[str, np.ndarray]
    erosion_px: int
    window_px: int


def fuse(
    master_name: str,
    master: np.ndarray,
    aligned: dict[str, np.ndarray],
    plant_mask: np.ndarray,
    crop: tuple[int, int, int, int],
    erosion_px: int,
    window_px: int,
) -> FusedProducts:
    """Common eroded plant mask and locally averaged intensities (thesis Ch. VI §5.5).

    Parameters
    ----------
    master_name
        Key of the master in the output.
    master
        Master image, H x W.
    aligned
        Aligned slaves (master frame, NaN = no value).
    plant_mask
        Master plant mask (bool, H x W).
    crop
        Common zone ``(x0, y0, x1, y1)``.
    erosion_px
        Erosion radius of the common plant mask.
    window_px
        Side of the averaging window (1 = none).

    Returns
    -------
    FusedProducts
    """
    common = np.asarray(plant_mask, bool).copy()
    for img in aligned.values():
        v = np.isfinite(img)
        common &= v.all(axis=2) if v.ndim == 3 else v
    eroded = erode(common, erosion_px)
    x0, y0, x1, y1 = crop
    out: dict[str, np.ndarray] = {}
    for name, img in {master_name: np.asarray(master, np.float32), **aligned}.items():
        avg = local_mean(img, common, window_px)
        avg[~eroded] = np.nan
        out[name] = avg[y0:y1, x0:x1]
    return FusedProducts(crop, eroded[y0:y1, x0:x1], out, erosion_px, window_px)
