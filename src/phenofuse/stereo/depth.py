"""Depth, 3-D points and height in the left camera's original pixel grid.

* Depth ``z = b * f / d`` (thesis Eq. 2), ``b`` the baseline (m), ``f`` the rectified focal
  length (px), ``d`` the disparity in full-resolution rectified px.
* The disparity is computed on the rectified (and binned) grid; every original left pixel
  is sent to its rectified position (undistortion + the rectifying rotation ``R1``), the
  disparity is sampled there (bilinear; a gap among the four neighbours gives a gap), the
  rectified 3-D point is rebuilt and rotated back into the left camera frame. Depth is that
  point's ``z`` in the left camera frame.
* Height ``= camera-ground distance - depth``: the ground is taken perpendicular to the left
  camera's optical axis (nadir pod), at the distance given in the configuration or estimated
  from visible soil pixels (the deepest mode of their matched depths, see
  :func:`estimate_ground_distance`).
"""

from __future__ import annotations

import cv2
import numpy as np

from phenofuse.stereo.rectify import Rectification


def depth_from_disparity(
    disparity: np.ndarray, focal_px: float, baseline_m: float, scale: float = 1.0
) -> np.ndarray:
    """Depth ``z = b f / d`` of a disparity map.

    Parameters
    ----------
    disparity
        Disparity map (px of the matching grid), NaN = none.
    focal_px
        Rectified focal length at full resolution (px).
    baseline_m
        Stereo baseline (m).
    scale
        Full-resolution px per matching-grid px (the binning factor).

    Returns
    -------
    numpy.ndarray
        float32 depth (m), NaN where the disparity is missing or not positive.
    """
    d = np.asarray(disparity, dtype=np.float32) * np.float32(scale)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float32(focal_px * baseline_m) / d
    z[~(d > 0)] = np.nan
    return z.astype(np.float32)


def left_points(
    disparity: np.ndarray, rectification: Rectification, binning: int = 1
) -> np.ndarray:
    """3-D point seen by every original left pixel, in the left camera frame.

    Parameters
    ----------
    disparity
        float32 disparity on the rectified grid binned by ``binning`` (px of that grid),
        NaN = none.
    rectification
        The pair's rectification.
    binning
        Binning factor between the rectified images and the matching grid.

    Returns
    -------
    numpy.ndarray
        float32 ``H x W x 3`` points (x, y, z) in metres in the left camera frame, NaN where
        no disparity is available; ``H x W`` is the original left image size.
    """
    mx, my = rectification.sampling_maps(binning)
    d = cv2.remap(
        np.asarray(disparity, dtype=np.float32),
        mx,
        my,
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float("nan"),
    )
    z = depth_from_disparity(d, rectification.focal_px, rectification.baseline_m, scale=binning)
    # rectified point = z * [(x_r - cx) / f, (y_r - cy) / f, 1]; left = R1^T @ rectified
    return z[..., None] * rectification.left_rays()


def deepest_mode(
    depths: np.ndarray, bin_m: float = 0.004, min_share: float = 0.05, smooth_bins: float = 1.0
) -> float:
    """Centre of the deepest mode of a depth sample (m), refined by the median around it.

    The histogram (``bin_m`` bins, Gaussian smoothing of ``smooth_bins`` bins) is searched
    for local maxima at least ``min_share`` as high as its highest bin; the deepest one is
    kept and the median of the depths within ``±2 bin_m`` of it returned. NaN when the
    sample is empty.
    """
    from scipy.ndimage import gaussian_filter1d

    v = np.asarray(depths, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    lo, hi = np.percentile(v, [0.1, 99.9])
    edges = np.arange(lo - bin_m, hi + 2 * bin_m, bin_m)
    hist, _ = np.histogram(v, bins=edges)
    h = gaussian_filter1d(hist.astype(float), smooth_bins) if smooth_bins > 0 else hist
    h = np.r_[0.0, h, 0.0]
    peaks = np.flatnonzero(
        (h[1:-1] >= h[:-2]) & (h[1:-1] > h[2:]) & (h[1:-1] >= min_share * h.max())
    )
    if peaks.size == 0:
        return float(np.median(v))
    centre = 0.5 * (edges[peaks[-1]] + edges[peaks[-1] + 1])
    near = v[np.abs(v - centre) <= 2 * bin_m]
    return float(np.median(near)) if near.size else float(centre)


def estimate_ground_distance(
    depth: np.ndarray,
    soil_mask: np.ndarray | None,
    min_soil_fraction: float = 0.001,
    fallback_percentile: float = 99.0,
    bin_m: float = 0.004,
    min_share: float = 0.05,
    max_plant_behind: float = 0.1,
) -> tuple[float, str]:
    """Camera-ground distance from the depth of visible soil.

    Soil seen through the small gaps of a canopy is mostly matched with the depth of the
    leaves around it (textureless shaded soil, the matching window straddling the gap), so
    the median of all soil depths lies centimetres above the ground. The ground is the
    *deepest mode* of the soil depths (:func:`deepest_mode`): the soil of the larger gaps,
    matched correctly, forms a peak behind the leaf-contaminated rest.

    Parameters
    ----------
    depth
        float32 depth map (m), NaN = none (preferably unfilled matches).
    soil_mask
        Boolean mask of soil (non-plant) pixels, or None when unknown.
    min_soil_fraction
        Share of the image that the soil pixels of the deepest mode (within ±2 bins) must
        cover for the soil estimate.
    fallback_percentile
        Percentile of all valid depths used otherwise (the deepest surfaces seen).
    bin_m, min_share
        Histogram bin (m) and smallest relative height of the deepest mode.
    max_plant_behind
        The ground lies behind the plants: a soil mode with more than this share of the
        other (plant) pixels' depths beyond it (by more than 2 bins) is not the ground (in a
        closed canopy, bright ears or sunlit leaves that the plant mask misses form a
        "soil" mode inside the canopy), and the fallback is used.

    Returns
    -------
    distance : float
        Camera-ground distance (m), NaN when no depth at all is available.
    method : str
        ``"soil_mode"`` (deepest mode of soil depths), ``"depth_p<percentile>"``
        (fallback) or ``"unavailable"``.
    """
    finite = np.isfinite(depth)
    if soil_mask is not None:
        soil = np.asarray(depth)[finite & soil_mask]
        if soil.size >= min_soil_fraction * depth.size and soil.size:
            g = deepest_mode(soil, bin_m, min_share)
            support = np.count_nonzero(np.abs(soil - g) <= 2 * bin_m)
            plant = np.asarray(depth)[finite & ~soil_mask]
            behind = np.mean(plant > g + 2 * bin_m) if plant.size else 0.0
            if (
                np.isfinite(g)
                and support >= min_soil_fraction * depth.size
                and behind <= max_plant_behind
            ):
                return g, "soil_mode"
    if not finite.any():
        return float("nan"), "unavailable"
    p = float(np.percentile(depth[finite], fallback_percentile))
    return p, f"depth_p{fallback_percentile:g}"


def height_map(depth: np.ndarray, ground_distance_m: float) -> np.ndarray:
    """Height above the ground ``= ground_distance_m - depth`` (float32 m, NaN kept)."""
    return (np.float32(ground_distance_m) - np.asarray(depth, dtype=np.float32)).astype(np.float32)
