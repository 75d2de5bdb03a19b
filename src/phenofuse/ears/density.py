"""Ear density from the count and the image footprint at ear height (thesis Eq. 9).

``footprint = 4 (z + 0.05)² tan(HFOV / 2) tan(VFOV / 2)``, z the median stereo depth of the
ear pixels (camera to ear tops, m), + 0.05 m to reach the middle of the ear layer;
``ears/m² = count / footprint``. Without stereo (or with too few valid ear depths) a
configured distance is used and the result says so, for the capture's qc.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.params.ears import EarParams

__all__ = [
    "EarDensity",
    "ear_density",
    "ear_top_depth",
    "footprint_m2",
    "ground_sampling_mm",
    "resolution_check",
]


def footprint_m2(distance_m: float, hfov_deg: float, vfov_deg: float) -> float:
    """Ground footprint of a nadir pinhole camera at ``distance_m`` (m²).

    Parameters
    ----------
    distance_m : float
        Camera to plane distance (m); Eq. 9 uses ``z + 0.05``.
    hfov_deg, vfov_deg : float
        Horizontal and vertical fields of view (degrees).

    Returns
    -------
    float
        ``4 d² tan(HFOV/2) tan(VFOV/2)`` in m².
    """
    return (
        4.0
        * distance_m**2
        * math.tan(math.radians(hfov_deg) / 2)
        * math.tan(math.radians(vfov_deg) / 2)
    )


def ground_sampling_mm(width_px: int, hfov_deg: float, distance_m: float) -> float:
    """Ground sampling distance of a nadir pinhole camera at ``distance_m`` (mm per pixel).

    ``2 d tan(HFOV / 2) / width``: the thesis RGB camera (2560 px, 44.3°) samples
    0.45 mm at 1.4 m.
    """
    return 2000.0 * distance_m * math.tan(math.radians(hfov_deg) / 2) / width_px


def resolution_check(
    width_px: int,
    hfov_deg: float,
    params: EarParams,
    depth: np.ndarray | None = None,
) -> tuple[float, float, str | None]:
    """Whether an RGB image is fine enough for the ear detector.

    The distance is the median plausible depth of the image (``depth_range_m``) when a
    depth map is given, else ``default_ear_distance_m``.

    Returns
    -------
    tuple
        ``(ground sampling mm/px, distance m, message)``; ``message`` is None when the
        image may be detected on, else says why not and what to do.
    """
    d = params.default_ear_distance_m
    if depth is not None:
        z = np.asarray(depth, dtype=float)
        lo, hi = params.depth_range_m
        z = z[np.isfinite(z) & (z >= lo) & (z <= hi)]
        if z.size >= params.min_depth_pixels:
            d = float(np.median(z))
    gsd = ground_sampling_mm(width_px, hfov_deg, d)
    limit = params.max_ground_sampling_mm
    if limit is None or gsd <= limit:
        return gsd, d, None
    return (
        gsd,
        d,
        f"the RGB image samples {gsd:.2f} mm per pixel at {d:.2f} m, coarser than "
        f"[ears] max_ground_sampling_mm = {limit:g}: the detector would see ears a few "
        "pixels wide and report leaves as ears, so no ears are counted (use a full- or "
        "half-resolution RGB image, or raise the limit for a model trained at that scale)",
    )


def ear_top_depth(depth: np.ndarray, ear_mask: np.ndarray, params: EarParams) -> tuple[float, int]:
    """Median depth of the ear pixels.

    Parameters
    ----------
    depth : numpy.ndarray
        float H' x W' depth map (m, NaN = no value), in the frame of the RGB image used for
        the ears (any resolution: the mask is resampled to it by nearest neighbour).
    ear_mask : numpy.ndarray
        bool H x W ear mask.
    params : EarParams
        ``depth_range_m`` (plausible depths).

    Returns
    -------
    median_m : float
        Median depth of the valid ear pixels (NaN when none).
    n_valid : int
        Number of valid ear-pixel depths.
    """
    depth = np.asarray(depth, np.float64)
    mask = np.asarray(ear_mask, bool)
    if depth.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {depth.shape}")
    if mask.shape != depth.shape:
        mask = (
            cv2.resize(
                mask.astype(np.uint8),
                (depth.shape[1], depth.shape[0]),
                interpolation=cv2.INTER_NEAREST,
            )
            > 0
        )
    lo, hi = params.depth_range_m
    vals = depth[mask]
    vals = vals[np.isfinite(vals) & (vals >= lo) & (vals <= hi)]
    if vals.size == 0:
        return float("nan"), 0
    return float(np.median(vals)), int(vals.size)


@dataclass(frozen=True)
class EarDensity:
    """Ears per m² of one capture.

    Attributes
    ----------
    density_m2 : float
        Ears per square metre.
    footprint_m2 : float
        Image footprint at mid-ear height (m²).
    distance_m : float
        Camera to mid-ear distance used (m): ear-top depth (stereo median or the configured
        default) + offset.
    ear_top_depth_m : float
        Median stereo depth of the ear pixels (m); NaN when the default was used.
    n_depth_pixels : int
        Valid ear-pixel depths behind the median.
    source : str
        ``stereo`` or ``default``.
    qc : tuple of str
        ``ear_distance_default:no_stereo`` or ``ear_distance_default:few_ear_depths`` when
        the configured distance was used.
    """

    density_m2: float
    footprint_m2: float
    distance_m: float
    ear_top_depth_m: float
    n_depth_pixels: int
    source: str
    qc: tuple[str, ...] = ()


def ear_density(
    count: float,
    ear_mask: np.ndarray,
    params: EarParams,
    depth: np.ndarray | None = None,
    *,
    hfov_deg: float,
    vfov_deg: float,
) -> EarDensity:
    """Ears per m² from the count, the ear mask and the stereo depth (Eq. 9).

    Parameters
    ----------
    count : float
        Ears in the image (the junction-corrected count).
    ear_mask : numpy.ndarray
        bool H x W ear mask.
    params : EarParams
        ``ear_depth_offset_m``, ``default_ear_distance_m``, ``min_depth_pixels``,
        ``depth_range_m``.
    depth : numpy.ndarray, optional
        float depth map (m, NaN = no value) in the ear image's frame; None = no stereo.
    hfov_deg, vfov_deg : float
        Fields of view of the RGB camera (degrees).

    Returns
    -------
    EarDensity
    """
    qc: tuple[str, ...] = ()
    z, n = float("nan"), 0
    if depth is None:
        qc = ("ear_distance_default:no_stereo",)
    else:
        z, n = ear_top_depth(depth, ear_mask, params)
        if n < params.min_depth_pixels:
            qc = ("ear_distance_default:few_ear_depths",)
    if qc:
        distance = params.default_ear_distance_m + params.ear_depth_offset_m
        source, z_out = "default", float("nan")
    else:
        distance, source, z_out = z + params.ear_depth_offset_m, "stereo", z
    fp = footprint_m2(distance, hfov_deg, vfov_deg)
    return EarDensity(float(count) / fp, fp, distance, z_out, n, source, qc)
