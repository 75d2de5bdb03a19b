"""Automatic quality assessment of registrations (SPEC §4 validation).

* slave image checks (black / flat, blurred) before anything is warped;
* plausibility of each transform against the DDTM expectation (corner shifts, footprint area
  and convexity of the warped border, B-spline Jacobian folds and local displacement);
* accuracy indicators: plant-mask error (900 vs 800 nm), control-point error in mm at the
  canopy, normalised mutual information;
* visuals for the report: checkerboard and false-colour overlay (arrays).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.register.params import PlausibilityParams
from phenofuse.register.transform import (
    BlackImageError,
    BlurredImageError,
    Transform,
    apply_homography,
    grey,
    normalise,
)


@dataclass(frozen=True)
class Plausibility:
    """Verdict on one transform.

    Attributes
    ----------
    ok : bool
        True when every check passed.
    reason : str
        Empty, or the first failed check (e.g. ``"corner_shift 85.2 px > 60"``).
    metrics : dict[str, float]
        The measured quantities.
    """

    ok: bool
    reason: str = ""
    metrics: dict[str, float] = field(default_factory=dict)


def sharpness(image: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Scale-free sharpness: variance of the Laplacian over the variance of the image.

    Computed after a 1-px Gaussian (noise) on the valid pixels (eroded by 3 px); a Gaussian
    blur of sigma 3 px divides it by ~30, contrast changes leave it unchanged.
    """
    x = grey(image)
    v = np.isfinite(x) if valid is None else (valid & np.isfinite(x))
    if not np.any(v):
        return 0.0
    x = np.where(v, x, float(np.mean(x[v]))).astype(np.float32)
    lap = cv2.Laplacian(cv2.GaussianBlur(x, (0, 0), 1.0), cv2.CV_32F)
    v = cv2.erode(v.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    var = float(x[v].var()) if np.any(v) else 0.0
    return float(lap[v].var()) / var if var > 0 else 0.0


def check_black(image: np.ndarray, full_scale: float | None, params: PlausibilityParams) -> None:
    """Raise :class:`BlackImageError` for a black or flat image.

    Parameters
    ----------
    image
        Slave image (raw DN, or °C for thermal).
    full_scale
        Largest DN of the sensor; None (float images): the range is compared with
        ``max(1, |p99.5|)``.
    params
        ``black_fraction``: smallest robust range (p0.5-p99.5) as a share of full scale.
    """
    x = grey(image)
    finite = x[np.isfinite(x)]
    if finite.size == 0:
        raise BlackImageError("no finite pixel")
    lo, hi = np.percentile(finite[:: max(1, finite.size // 200_000)], [0.5, 99.5])
    scale = full_scale if full_scale else max(1.0, abs(float(hi)))
    if hi - lo <= params.black_fraction * scale:
        raise BlackImageError(
            f"robust range {hi - lo:.3g} <= {params.black_fraction} x full scale {scale:.4g}"
        )


def check_blur(
    master: np.ndarray, prewarped_slave: np.ndarray, params: PlausibilityParams
) -> float:
    """Raise :class:`BlurredImageError` when the slave is much less sharp than the master.

    Both images are compared in the master frame (slave pre-warped by the DDTM), on the
    pixels valid in both.

    Returns
    -------
    float
        Sharpness ratio slave / master.
    """
    valid = np.isfinite(prewarped_slave) & np.isfinite(grey(master))
    sm = sharpness(master, valid)
    ss = sharpness(prewarped_slave, valid)
    ratio = ss / sm if sm > 0 else float("inf")
    if ratio < params.blur_ratio_min:
        raise BlurredImageError(f"sharpness ratio {ratio:.3f} < {params.blur_ratio_min}")
    return ratio


def _footprint(H: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    w, h = size_wh
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
    return apply_homography(H, corners)


def homography_plausibility(
    H: np.ndarray,
    H_ddtm: np.ndarray,
    slave_size_wh: tuple[int, int],
    params: PlausibilityParams,
) -> Plausibility:
    """Plausibility of a global slave -> master homography against the DDTM expectation.

    Checks: finite, the warped slave border (its 4 corners) is a convex quadrilateral in
    front of the camera, its corners move at most ``max_corner_shift_px`` from where the DDTM
    puts them, and its area changes by at most ``max_area_change``.
    """
    if H is None or not np.all(np.isfinite(H)):
        return Plausibility(False, "non-finite transform")
    q = _footprint(H, slave_size_wh)
    q0 = _footprint(H_ddtm, slave_size_wh)
    if not np.all(np.isfinite(q)):
        return Plausibility(False, "slave border maps behind the camera")
    shift = float(np.max(np.linalg.norm(q - q0, axis=1)))
    area = abs(cv2.contourArea(q.astype(np.float32)))
    area0 = abs(cv2.contourArea(q0.astype(np.float32)))
    change = abs(area / area0 - 1.0) if area0 > 0 else float("inf")
    metrics = {"corner_shift_px": shift, "area_change": change}
    if not cv2.isContourConvex(q.astype(np.float32).reshape(-1, 1, 2)):
        return Plausibility(False, "warped border is not convex (folded homography)", metrics)
    if shift > params.max_corner_shift_px:
        return Plausibility(
            False, f"corner_shift {shift:.1f} px > {params.max_corner_shift_px:g}", metrics
        )
    if change > params.max_area_change:
        return Plausibility(
            False, f"area_change {change:.3f} > {params.max_area_change:g}", metrics
        )
    return Plausibility(True, "", metrics)


def field_plausibility(metrics: dict[str, float], params: PlausibilityParams) -> Plausibility:
    """Plausibility of a B-spline field from its metrics (Jacobian folds, local displacement)."""
    jmin, jmax = metrics.get("min_jacobian", np.nan), metrics.get("max_jacobian", np.nan)
    disp = metrics.get("max_displacement_px", np.nan)
    m = {"min_jacobian": jmin, "max_jacobian": jmax, "max_displacement_px": disp}
    if not np.isfinite(jmin) or jmin < params.min_jacobian:
        return Plausibility(False, f"jacobian min {jmin:.3f} < {params.min_jacobian:g} (fold)", m)
    if jmax > params.max_jacobian:
        return Plausibility(False, f"jacobian max {jmax:.2f} > {params.max_jacobian:g}", m)
    if disp > params.max_local_displacement_px:
        return Plausibility(
            False, f"local displacement {disp:.1f} px > {params.max_local_displacement_px:g}", m
        )
    return Plausibility(True, "", m)


def plant_mask_error(
    master_mask: np.ndarray, slave_mask: np.ndarray, valid: np.ndarray | None = None
) -> float:
    """Plant-mask error (SPEC §4): % of slave plant pixels that are not plant in the master.

    Parameters
    ----------
    master_mask, slave_mask
        Boolean plant masks in the master frame (slave mask from the aligned slave).
    valid
        Pixels where the aligned slave has a value.

    Returns
    -------
    float
        Percentage (0-100); NaN when the slave mask is empty.
    """
    s = slave_mask if valid is None else (slave_mask & valid)
    n = int(s.sum())
    return float(100.0 * (s & ~master_mask).sum() / n) if n else float("nan")


def control_point_error_mm(
    transform: Transform,
    master_px: np.ndarray,
    slave_px: np.ndarray,
    depth_m: np.ndarray,
    slave_focal_px: float,
) -> np.ndarray:
    """Control-point error in mm at the canopy, per point.

    The slave position predicted by ``transform`` for each master control point is compared
    with its true slave position; the pixel distance is converted to a distance on the
    object with the point's depth in the slave frame: ``e = |q_pred - q_true| z / f``.

    Parameters
    ----------
    transform
        Slave -> master transform under test.
    master_px, slave_px
        N x 2 true correspondences (px).
    depth_m
        N depths of the points in the slave frame (m) (or a scalar canopy distance).
    slave_focal_px
        Slave focal length (px).

    Returns
    -------
    numpy.ndarray
        N errors in mm (NaN where the transform gives no position).
    """
    pred = transform.map_points(master_px)
    d = np.linalg.norm(pred - np.asarray(slave_px, float), axis=1)
    return d * np.asarray(depth_m, float) / float(slave_focal_px) * 1000.0


def correspondence_control_points(
    correspondence: np.ndarray,
    visible: np.ndarray,
    depth_m: np.ndarray,
    mask: np.ndarray | None = None,
    n: int = 200,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw true control points from a dense master -> slave correspondence (simulator truth).

    Parameters
    ----------
    correspondence
        H x W x 2 slave pixel (x, y) of each master pixel (px).
    visible
        H x W bool, the master point is visible in the slave.
    depth_m
        H x W master-frame depth (m), NaN = no surface.
    mask
        Optional H x W bool restriction (e.g. the master plant mask: "canopy" points).
    n
        Number of points (fewer when fewer pixels qualify).
    seed
        Seed of the random draw.

    Returns
    -------
    master_px, slave_px : numpy.ndarray
        N x 2 master and true slave pixel positions (px).
    depth : numpy.ndarray
        N depths of the points (m), for :func:`control_point_error_mm`.
    """
    ok = visible & np.isfinite(depth_m) & np.all(np.isfinite(correspondence), axis=2)
    if mask is not None:
        ok &= mask
    ys, xs = np.nonzero(ok)
    idx = np.random.default_rng(seed).choice(len(ys), size=min(n, len(ys)), replace=False)
    ys, xs = ys[idx], xs[idx]
    master_px = np.stack([xs, ys], axis=1).astype(float)
    return master_px, correspondence[ys, xs].astype(float), depth_m[ys, xs].astype(float)


def mutual_information(
    a: np.ndarray, b: np.ndarray, valid: np.ndarray | None = None, bins: int = 64
) -> float:
    """Normalised mutual information (Studholme, in [1, 2]) of two images on valid pixels."""
    from skimage.metrics import normalized_mutual_information

    x, y = grey(a), grey(b)
    v = np.isfinite(x) & np.isfinite(y)
    if valid is not None:
        v &= valid
    if v.sum() < 100:
        return float("nan")
    return float(normalized_mutual_information(x[v], y[v], bins=bins))


def checkerboard(master: np.ndarray, aligned: np.ndarray, tile_px: int = 64) -> np.ndarray:
    """Checkerboard of master and aligned slave tiles (uint8 H x W) for visual QA."""
    m = (np.clip(normalise(master), 0, 1) * 255).astype(np.uint8)
    s = (np.clip(normalise(aligned), 0, 1) * 255).astype(np.uint8)
    h, w = m.shape
    ys, xs = np.mgrid[0:h, 0:w]
    pick = ((ys // tile_px) + (xs // tile_px)) % 2 == 1
    return np.where(pick, s, m)


def overlay(master: np.ndarray, aligned: np.ndarray) -> np.ndarray:
    """False-colour overlay (uint8 H x W x 3, RGB): master magenta, slave green; grey = aligned."""
    m = (np.clip(normalise(master), 0, 1) * 255).astype(np.uint8)
    s = (np.clip(normalise(aligned), 0, 1) * 255).astype(np.uint8)
    return np.stack([m, s, m], axis=-1)
