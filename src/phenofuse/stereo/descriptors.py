"""3-D descriptors of the canopy from the height map and the 3-D points (SPEC §2).

* Height descriptors: median, 75th and 95th percentiles and mean of plant-pixel heights.
* Ear-top height: mean over ear objects of each object's 95th-percentile height.
* Leaf angle: a plane is fitted (total least squares: smallest eigenvector of the 3-D
  covariance) to the leaf points of a window around each sampled leaf pixel; the leaf angle
  is the zenith angle of the plane's normal, i.e. its angle to the vertical.
* Plausible height %: share of plant pixels whose height lies between the ground and the
  plausible top (``plausible_min_distance_m`` below the cameras).
* Canopy distance: median depth of the plant pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

Trait = tuple[float, str]


@dataclass(frozen=True)
class LeafAngles:
    """Leaf zenith angles from local plane fits.

    Attributes
    ----------
    mean_deg : float
        Mean zenith angle of the fitted normals (deg), NaN when no plane could be fitted.
    angles_deg : numpy.ndarray
        Zenith angle of each fitted plane (deg, 0 = horizontal leaf, 90 = vertical).
    bin_edges_deg : numpy.ndarray
        Edges of the distribution's bins (deg, 0-90).
    fractions : numpy.ndarray
        Share of fitted planes in each bin (sums to 1 when any plane was fitted).
    """

    mean_deg: float
    angles_deg: np.ndarray
    bin_edges_deg: np.ndarray
    fractions: np.ndarray


def height_descriptors(
    height: np.ndarray, plant_mask: np.ndarray, min_pixels: int = 1
) -> dict[str, Trait]:
    """Median, p75, p95 and mean height of plant pixels with a height.

    Parameters
    ----------
    height
        float32 height map (m), NaN = none.
    plant_mask
        Boolean plant mask, same shape.
    min_pixels
        Fewest plant pixels with a height needed; fewer gives an empty dict.

    Returns
    -------
    dict
        ``{"height_median": (value, "m"), "height_p75": ..., "height_p95": ...,
        "height_mean": ...}``.
    """
    v = np.asarray(height)[plant_mask & np.isfinite(height)]
    if v.size < max(1, min_pixels):
        return {}
    p50, p75, p95 = np.percentile(v, [50, 75, 95])
    return {
        "height_median": (float(p50), "m"),
        "height_p75": (float(p75), "m"),
        "height_p95": (float(p95), "m"),
        "height_mean": (float(np.mean(v)), "m"),
    }


def ear_top_height(height: np.ndarray, ear_mask: np.ndarray, min_pixels: int = 20) -> float:
    """Mean over ear objects of each object's 95th-percentile height (m).

    Parameters
    ----------
    height
        float32 height map (m).
    ear_mask
        Boolean ear mask; objects are its 8-connected components.
    min_pixels
        Objects with fewer pixels with a height are ignored.

    Returns
    -------
    float
        Ear-top height (m), NaN when no object qualifies.
    """
    n, labels = cv2.connectedComponents(np.asarray(ear_mask, np.uint8), connectivity=8)
    finite = np.isfinite(height)
    lab = labels[finite & (labels > 0)]
    val = np.asarray(height)[finite & (labels > 0)]
    if lab.size == 0:
        return float("nan")
    order = np.argsort(lab, kind="stable")
    lab, val = lab[order], val[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    ends = np.r_[starts[1:], lab.size]
    tops = [
        np.percentile(val[s:e], 95)
        for s, e in zip(starts, ends, strict=True)
        if e - s >= min_pixels
    ]
    return float(np.mean(tops)) if tops else float("nan")


def plausible_height_pct(
    height: np.ndarray,
    plant_mask: np.ndarray,
    ground_distance_m: float,
    min_distance_m: float = 0.6,
) -> float:
    """Share (%) of plant pixels whose height lies in ``[0, ground_distance - min_distance]``.

    Plant pixels without a height count as implausible (thesis Fig. 13).
    """
    n = int(np.count_nonzero(plant_mask))
    if n == 0:
        return float("nan")
    h = np.asarray(height)[plant_mask]
    top = ground_distance_m - min_distance_m
    ok = np.isfinite(h) & (h >= 0.0) & (h <= top)
    return float(100.0 * np.count_nonzero(ok) / n)


def leaf_angles(
    points: np.ndarray,
    leaf_mask: np.ndarray,
    window: int = 31,
    min_fraction: float = 0.6,
    stride: int = 4,
    bin_deg: float = 10.0,
    up: np.ndarray | None = None,
    max_residual_m: float | None = 0.002,
) -> LeafAngles:
    """Leaf zenith angles from planes fitted to the 3-D points of leaf pixels.

    Parameters
    ----------
    points
        float32 ``H x W x 3`` points (m) in a camera frame, NaN = none.
    leaf_mask
        Boolean ``H x W`` leaf mask.
    window
        Side of the square pixel window fitted by one plane (px).
    min_fraction
        Share of the window that must be leaf pixels with a point.
    stride
        Planes are fitted around every ``stride``-th pixel in x and y.
    bin_deg
        Bin width of the returned distribution (deg).
    up
        Vertical direction in the points' frame; default ``(0, 0, 1)`` (nadir camera: the
        optical axis is vertical).
    max_residual_m
        Windows whose points lie farther than this from their plane (RMS, m) are not planar
        (a depth edge, mixed surfaces) and are left out; None keeps every fit.

    Returns
    -------
    LeafAngles
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float) / np.linalg.norm(up)
    pts = np.asarray(points)
    use = leaf_mask & np.all(np.isfinite(pts), axis=2)
    edges = np.arange(0.0, 90.0 + 1e-9, bin_deg)
    if edges[-1] < 90.0:
        edges = np.r_[edges, 90.0]
    if not use.any():
        return LeafAngles(float("nan"), np.zeros(0), edges, np.zeros(len(edges) - 1))
    # Centre on the mean leaf point so that float64 sums keep their precision; window
    # sums come from integral images, read only at the sampled window centres.
    centre = pts[use].mean(axis=0).astype(np.float64)
    H, W = use.shape
    r = window // 2
    cy, cx = np.mgrid[stride // 2 : H : stride, stride // 2 : W : stride]
    keep = use[cy, cx]
    cy, cx = cy[keep], cx[keep]
    y0, y1 = np.clip(cy - r, 0, H), np.clip(cy + r + 1, 0, H)
    x0, x1 = np.clip(cx - r, 0, W), np.clip(cx + r + 1, 0, W)

    def window_sum(a: np.ndarray) -> np.ndarray:
        ii = cv2.integral(a, sdepth=cv2.CV_64F)
        return ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]

    n = window_sum(use.astype(np.float64))
    ok = n >= min_fraction * window * window
    if not ok.any():
        return LeafAngles(float("nan"), np.zeros(0), edges, np.zeros(len(edges) - 1))
    cy, cx, y0, y1, x0, x1, n = cy[ok], cx[ok], y0[ok], y1[ok], x0[ok], x1[ok], n[ok]
    p = [
        np.where(use, pts[..., k] - np.float32(centre[k]), 0.0).astype(np.float64) for k in range(3)
    ]
    s = [window_sum(p[k]) / n for k in range(3)]
    cov = np.empty((n.size, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            c = window_sum(p[i] * p[j]) / n - s[i] * s[j]
            cov[:, i, j] = c
            cov[:, j, i] = c
    vals, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]
    if max_residual_m is not None:
        planar = np.sqrt(np.maximum(vals[:, 0], 0.0)) <= max_residual_m
        normals = normals[planar]
        if normals.shape[0] == 0:
            return LeafAngles(float("nan"), np.zeros(0), edges, np.zeros(len(edges) - 1))
    cosang = np.clip(np.abs(normals @ up), 0.0, 1.0)
    angles = np.degrees(np.arccos(cosang))
    hist, _ = np.histogram(angles, bins=edges)
    return LeafAngles(float(angles.mean()), angles, edges, hist / max(1, hist.sum()))


def height_traits(
    height: np.ndarray,
    plant_mask: np.ndarray,
    ear_mask: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    ground_distance_m: float | None = None,
    plausible_min_distance_m: float = 0.6,
    min_plant_pixels: int = 100,
    min_ear_pixels: int = 20,
) -> dict[str, Trait]:
    """Height traits of one capture (trait vocabulary of DESIGN.md).

    Parameters
    ----------
    height
        float32 height map (m), NaN = none.
    plant_mask
        Boolean plant mask.
    ear_mask
        Optional boolean ear mask (``ear_top_height``).
    depth
        Optional float32 depth map (m) (``canopy_distance``).
    ground_distance_m
        Camera-ground distance (m) (``plausible_height_pct``).
    plausible_min_distance_m
        Plausible top as a distance below the cameras (m).
    min_plant_pixels, min_ear_pixels
        Smallest samples for the height descriptors and for one ear object.

    Returns
    -------
    dict
        Trait name -> (value, unit); traits that cannot be computed are absent.
    """
    plant_mask = np.asarray(plant_mask, bool)
    out = height_descriptors(height, plant_mask, min_plant_pixels)
    if ground_distance_m is not None and np.isfinite(ground_distance_m) and plant_mask.any():
        pct = plausible_height_pct(height, plant_mask, ground_distance_m, plausible_min_distance_m)
        out["plausible_height_pct"] = (pct, "%")
    if depth is not None:
        v = np.asarray(depth)[plant_mask & np.isfinite(depth)]
        if v.size >= min_plant_pixels:
            out["canopy_distance"] = (float(np.median(v)), "m")
    if ear_mask is not None:
        top = ear_top_height(height, np.asarray(ear_mask, bool), min_ear_pixels)
        if np.isfinite(top):
            out["ear_top_height"] = (top, "m")
    return out
