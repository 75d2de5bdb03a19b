"""Organ masks on BRF maps (SPEC §5, thesis Ch. VII §4.3 and Ch. VIII §3).

1. Plant vs soil: the 800-nm BRF above the first local minimum of its histogram
   (:func:`phenofuse.segment.plant.first_histogram_minimum`). Under strong direct sun
   (cloudiness index ``CT < 0.90``) sunlit soil reaches the 800-nm level of shaded leaves, so
   the plant pixels low in 800 nm are re-tested: dark in the 490-nm band and / or green in
   RGB (Excess Red below its threshold), ``strong_sun_combine`` choosing "any" (default:
   keeps shaded, brown damaged leaves, which fail the colour test) or "all" (stricter on dark
   soils).
2. Ears: the deep-learning ear mask when given (registered to the master); leaves =
   plant − ears.
3. Sunny vs shady leaves: Otsu threshold on the 800-nm BRF of the leaf pixels, then a 3 × 3
   median (majority of the leaf neighbours) on the sunny mask.
4. Foliar damage: leaf pixels with ``NDVI = (R800 − R680) / (R800 + R680) < 0.73``, opened
   by a 3 × 3 disk so the 1-px leaf rims (leaf / soil mixed pixels, low NDVI) do not count.

Outputs follow the data contract: ``labels`` uint8 (0 soil, 1 leaf, 2 ear), ``sunlit`` and
``damage`` bool.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.segment.params import OrganParams
from phenofuse.segment.plant import Threshold, excess_red, first_histogram_minimum

__all__ = ["LABEL_EAR", "LABEL_LEAF", "LABEL_SOIL", "OrganMasks", "OrganParams", "organ_masks"]

LABEL_SOIL = 0
LABEL_LEAF = 1
LABEL_EAR = 2


@dataclass(frozen=True)
class OrganMasks:
    """Organ masks of one capture (master frame).

    Attributes
    ----------
    labels : numpy.ndarray
        uint8 H x W: 0 soil / background, 1 leaf, 2 ear.
    sunlit : numpy.ndarray
        bool H x W, sunny leaf pixels (a subset of the leaves).
    damage : numpy.ndarray
        bool H x W, damaged leaf pixels (a subset of the leaves).
    nir_threshold : Threshold
        800-nm plant threshold (BRF) and how it was found.
    sunlit_threshold : float
        Otsu threshold on the 800-nm leaf BRF (NaN when too few leaf pixels).
    strong_sun_rule : bool
        Whether the blue / ExR soil tests were applied.
    qc : tuple of str
        Flags (``strong_sun_rule_partial:no_rgb``, ``too_few_leaf_pixels``...).
    """

    labels: np.ndarray
    sunlit: np.ndarray
    damage: np.ndarray
    nir_threshold: Threshold
    sunlit_threshold: float
    strong_sun_rule: bool
    qc: tuple[str, ...] = ()

    @property
    def plant(self) -> np.ndarray:
        """bool H x W: leaves and ears."""
        return self.labels != LABEL_SOIL

    @property
    def leaves(self) -> np.ndarray:
        """bool H x W: leaf pixels."""
        return self.labels == LABEL_LEAF

    @property
    def ears(self) -> np.ndarray:
        """bool H x W: ear pixels."""
        return self.labels == LABEL_EAR


def _band_index(band_nm: Sequence[float], wanted: float, tolerance: float) -> int | None:
    bands = np.asarray(band_nm, dtype=float)
    i = int(np.argmin(np.abs(bands - wanted)))
    return i if abs(bands[i] - wanted) <= tolerance else None


def _majority(mask: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    """Median filter of a binary mask over the valid pixels of each window (ties keep the
    centre value)."""
    if size <= 1:
        return mask & valid
    m = (mask & valid).astype(np.float32)
    v = valid.astype(np.float32)
    k = (size, size)
    on = cv2.boxFilter(m, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    n = cv2.boxFilter(v, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    out = np.where(2 * on > n, True, np.where(2 * on < n, False, mask))
    return out & valid


def organ_masks(
    brf: np.ndarray,
    band_nm: Sequence[float],
    params: OrganParams | None = None,
    cloudiness_index: float | None = None,
    rgb: np.ndarray | None = None,
    ear_mask: np.ndarray | None = None,
) -> OrganMasks:
    """Soil / leaf / ear labels, sunny leaves and foliar damage from a BRF stack.

    Parameters
    ----------
    brf
        float H x W x C BRF stack (NaN = no value), pages at ``band_nm``.
    band_nm
        Centre wavelength of each page (nm); 800 nm is required, 680 nm for damage, 490 nm
        for the strong-sun rule.
    params
        Thresholds and bands.
    cloudiness_index
        CT of the capture (Eq. 16); None or NaN = unknown (no strong-sun rule).
    rgb
        Optional H x W x 3 RGB image registered to the master (any scale) for ExR.
    ear_mask
        Optional bool H x W ear mask registered to the master.

    Returns
    -------
    OrganMasks
    """
    p = params or OrganParams()
    stack = np.asarray(brf)
    if stack.ndim == 2:
        stack = stack[..., None]
    if stack.ndim != 3 or stack.shape[2] != len(band_nm):
        raise ValueError(
            f"brf must be H x W x C with C = len(band_nm) = {len(band_nm)}, got {stack.shape}"
        )
    qc: list[str] = []
    i_nir = _band_index(band_nm, p.nir_band_nm, p.band_tolerance_nm)
    if i_nir is None:
        raise ValueError(f"no band within {p.band_tolerance_nm} nm of {p.nir_band_nm} nm")
    nir = stack[..., i_nir]
    shape = nir.shape

    # 1. plant vs soil ------------------------------------------------------------------
    scale = 255.0 / p.brf_full_scale
    threshold = first_histogram_minimum(
        nir,
        p.brf_full_scale,
        (p.nir_search_range[0] * scale, p.nir_search_range[1] * scale),
        p.histogram_bins,
        p.histogram_smoothing,
    )
    with np.errstate(invalid="ignore"):
        plant = nir > threshold.value
    strong = cloudiness_index is not None and bool(
        np.isfinite(cloudiness_index) and cloudiness_index < p.strong_sun_ct
    )
    applied = False
    if strong:
        i_blue = _band_index(band_nm, p.blue_band_nm, p.band_tolerance_nm)
        tests: list[np.ndarray] = []
        with np.errstate(invalid="ignore"):
            low = plant & (nir < p.low_nir_brf)
            if i_blue is not None:
                tests.append(stack[..., i_blue] < p.blue_threshold_brf)
            else:
                qc.append("strong_sun_rule_partial:no_blue")
            if rgb is not None:
                if np.shape(rgb)[:2] != shape:
                    raise ValueError(f"rgb shape {np.shape(rgb)} does not match the BRF {shape}")
                tests.append(np.nan_to_num(excess_red(rgb), nan=np.inf) < p.exr_threshold)
            else:
                qc.append("strong_sun_rule_partial:no_rgb")
        if tests:
            combine = np.logical_or if p.strong_sun_combine == "any" else np.logical_and
            keep = functools.reduce(combine, tests)
            plant &= ~(low & ~keep)
            applied = True

    # 2. ears and leaves ------------------------------------------------------------------
    labels = np.zeros(shape, np.uint8)
    labels[plant] = LABEL_LEAF
    if ear_mask is not None:
        ears = np.asarray(ear_mask, dtype=bool)
        if ears.shape != shape:
            raise ValueError(f"ear_mask shape {ears.shape} does not match the BRF {shape}")
        labels[ears] = LABEL_EAR
    leaves = labels == LABEL_LEAF

    # 3. sunny vs shady leaves ------------------------------------------------------------
    leaf_values = nir[leaves]
    leaf_values = leaf_values[np.isfinite(leaf_values)]
    if leaf_values.size >= p.min_leaf_pixels and np.ptp(leaf_values) > 0:
        from skimage.filters import threshold_otsu

        t_sun = float(threshold_otsu(leaf_values))
        with np.errstate(invalid="ignore"):
            sunlit = _majority(leaves & (nir > t_sun), leaves, p.sunlit_median_size)
    else:
        t_sun = float("nan")
        sunlit = np.zeros(shape, bool)
        qc.append("too_few_leaf_pixels")

    # 4. foliar damage --------------------------------------------------------------------
    i_red = _band_index(band_nm, p.red_band_nm, p.band_tolerance_nm)
    if i_red is not None:
        red = stack[..., i_red]
        with np.errstate(invalid="ignore", divide="ignore"):
            ndvi = (nir - red) / (nir + red)
            damage = leaves & (ndvi < p.damage_ndvi)
        if p.damage_opening_px > 0:
            r = p.damage_opening_px
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            damage = cv2.morphologyEx(damage.view(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    else:
        damage = np.zeros(shape, bool)
        qc.append("no_red_band:damage")

    return OrganMasks(labels, sunlit, damage, threshold, t_sun, applied, tuple(qc))
