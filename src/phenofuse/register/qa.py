"""Automatic quality assessment of registrations (docs/methods/registration.md#plausibility-qa).

* slave image checks (black / flat, blurred) before anything is warped;
* plausibility of each transform against the DDTM expectation: how far it reads the slave
  from where the DDTM does, in mm on the canopy, against a tolerance made of a calibration
  budget and the residual parallax of the scene's depth range (:func:`deviation_tolerance`);
  footprint area and convexity of the warped border; B-spline Jacobian folds;
* accuracy indicators: plant-mask error (900 vs 800 nm), control-point error in mm at the
  canopy, normalised mutual information;
* visuals for the report: checkerboard and false-colour overlay (arrays).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera
from phenofuse.params.registration import PlausibilityParams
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
        Empty, or the first failed check (e.g. ``"deviation from DDTM 56.1 mm ..."``).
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


@dataclass(frozen=True)
class Tolerance:
    """Allowed deviation of a refinement from the DDTM expectation (one slave, one capture).

    The rule is physical: ``mm = max_deviation_mm + parallax_factor * parallax_mm`` on the
    canopy at the DDTM distance, converted to pixels with each camera's focal length, so the
    same configuration holds at any image resolution.

    Attributes
    ----------
    mm : float
        Allowed deviation on the canopy at the DDTM distance (mm).
    parallax_mm : float
        Expected residual parallax between the nearest and farthest canopy depth (mm), the
        part of ``mm`` a global transform may legitimately correct beyond the DDTM.
    mm_per_slave_px, mm_per_master_px : float
        Ground sampling distance at the DDTM distance (mm / px): ``1000 z / f``.
    """

    mm: float
    parallax_mm: float = 0.0
    mm_per_slave_px: float = 1.0
    mm_per_master_px: float = 1.0

    @property
    def slave_px(self) -> float:
        """Allowed deviation in slave pixels."""
        return self.mm / self.mm_per_slave_px

    @property
    def master_px(self) -> float:
        """Allowed deviation in master pixels."""
        return self.mm / self.mm_per_master_px

    @classmethod
    def from_slave_px(cls, px: float, mm_per_master_px: float = 1.0) -> Tolerance:
        """A tolerance stated in slave pixels (uncalibrated starts, no camera geometry):
        ``mm`` is then in units of one slave pixel."""
        return cls(float(px), 0.0, 1.0, float(mm_per_master_px))


def depth_range(
    depth: np.ndarray, params: PlausibilityParams, mask: np.ndarray | None = None
) -> tuple[float, float]:
    """Nearest and farthest depth of the scene (m): percentiles of a master depth map.

    Parameters
    ----------
    depth
        H x W depth (m), NaN = no value (soil included: a global transform fits both).
    params
        ``depth_range_percentiles`` (robust to stereo outliers).
    mask
        Optional restriction of the pixels used.

    Returns
    -------
    tuple[float, float]
        ``(near, far)`` in m.

    Raises
    ------
    ValueError
        No valid depth.
    """
    z = np.asarray(depth, float)
    ok = np.isfinite(z) & (z > 0)
    if mask is not None:
        ok &= mask
    if not np.any(ok):
        raise ValueError("the depth map holds no valid depth")
    lo, hi = np.percentile(
        z[ok][:: max(1, int(ok.sum()) // 200_000)], params.depth_range_percentiles
    )
    return float(lo), float(hi)


def baseline_m(slave_camera: PinholeCamera, master_camera: PinholeCamera) -> float:
    """Slave-master camera offset perpendicular to the master's optical axis (m)."""
    d = np.asarray(slave_camera.C, float) - np.asarray(master_camera.C, float)
    axis = np.asarray(master_camera.R, float)[:, 2]
    return float(np.linalg.norm(d - (d @ axis) * axis))


def expected_parallax_mm(
    slave_camera: PinholeCamera,
    master_camera: PinholeCamera,
    distance_m: float,
    depth_range_m: tuple[float, float],
) -> float:
    """Residual parallax the DDTM at ``distance_m`` leaves between the depth extremes (mm).

    A point at depth ``z`` is displaced in the slave by ``f b (1/z - 1/d)`` px against the
    DDTM plane at ``d`` (``b``: baseline perpendicular to the axis), i.e. by
    ``b d |1/z - 1/d|`` on the canopy at ``d``. Between the nearest and farthest depth (the
    DDTM plane included) that is ``b d (1/z_near - 1/z_far)``: the largest correction a global
    transform can legitimately make beyond the DDTM.

    Parameters
    ----------
    slave_camera, master_camera
        Calibrated cameras (rig frame).
    distance_m
        DDTM distance from the master (m).
    depth_range_m
        Nearest and farthest scene depth from the master (m).

    Returns
    -------
    float
        Parallax range on the canopy at ``distance_m`` (mm).
    """
    near = min(float(depth_range_m[0]), float(distance_m))
    far = max(float(depth_range_m[1]), float(distance_m))
    if near <= 0:
        raise ValueError(f"the nearest depth must be > 0 (got {near})")
    b = baseline_m(slave_camera, master_camera)
    return 1000.0 * b * float(distance_m) * (1.0 / near - 1.0 / far)


def deviation_tolerance(
    slave_camera: PinholeCamera,
    master_camera: PinholeCamera,
    distance_m: float,
    params: PlausibilityParams,
    depth_range_m: tuple[float, float] | None = None,
) -> Tolerance:
    """Allowed deviation of a refinement from the DDTM for one slave (physical rule).

    ``mm = max_deviation_mm + parallax_factor * expected_parallax_mm`` with the depth range
    of the scene, or ``distance_m +- assumed_depth_range_m`` when no depth is known.

    Parameters
    ----------
    slave_camera, master_camera
        Calibrated cameras.
    distance_m
        DDTM distance from the master (m).
    params
        Plausibility parameters.
    depth_range_m
        ``(near, far)`` scene depth from the master (m), e.g. :func:`depth_range` of the
        stereo depth; None: ``distance_m -+ params.assumed_depth_range_m``.

    Returns
    -------
    Tolerance
        Allowed deviation in mm and its conversion to slave and master pixels.
    """
    d = float(distance_m)
    par = expected_parallax_mm(
        slave_camera, master_camera, d, scene_depth_range(d, params, depth_range_m)
    )
    return Tolerance(
        params.max_deviation_mm + params.parallax_factor * par,
        par,
        1000.0 * d / float(slave_camera.K[0, 0]),
        1000.0 * d / float(master_camera.K[0, 0]),
    )


def scene_depth_range(
    distance_m: float, params: PlausibilityParams, depth_range_m: tuple[float, float] | None
) -> tuple[float, float]:
    """``(near, far)`` depth (m) the plausibility rules use, the DDTM distance included:
    ``depth_range_m`` when known, else ``distance_m -+ params.assumed_depth_range_m``."""
    d = float(distance_m)
    if depth_range_m is None:
        r = params.assumed_depth_range_m
        depth_range_m = (max(0.05 * d, d - r), d + r)
    return min(float(depth_range_m[0]), d), max(float(depth_range_m[1]), d)


def missing_pose_hint(name: str, slave_camera: PinholeCamera, master_camera: PinholeCamera) -> str:
    """What to append to an "implausible" rejection when ``rig.toml`` gives the slave no pose.

    A slave centred on the master (``position_mm = [0, 0, 0]``, the default of a rig built
    by hand) has no parallax in the DDTM expected from the poses, so a correct refinement
    of its 10-30 px offset looks implausible. Returns ``""`` when the slave has a position
    (or is the master), else ``"; rig.toml gives NAME no pose (...): run 'phenofuse
    calibrate poses ...' or ..."`` (leading ``"; "``, so it can be appended to a reason).
    """
    if name == master_camera.name or not np.array_equal(slave_camera.C, master_camera.C):
        return ""
    rot = "" if np.allclose(slave_camera.R, master_camera.R) else ", a rotation only"
    return (
        f"; rig.toml gives {name} no pose (position_mm = [0, 0, 0]{rot}), so the "
        f"parallax of a camera beside the master is missing: run 'phenofuse calibrate poses "
        f"TARGET_IMAGES --target disks --rig rig.toml' (or 'phenofuse calibrate poses "
        f"--from-captures captures.csv --rig rig.toml'), give a target-calibrated DDTM "
        f"('phenofuse calibrate ddtm'), or raise [registration.plausibility] "
        f"max_deviation_mm"
    )


def ddtm_family(
    ddtm_at: Callable[[float], np.ndarray], near_far: tuple[float, float], n: int = 13
) -> list[np.ndarray]:
    """DDTM homographies of ``n`` planes evenly spaced in inverse depth between near and far
    (parallax is linear in 1/z, so the spacing is uniform in slave pixels)."""
    near, far = near_far
    inv = np.linspace(1.0 / near, 1.0 / far, n)
    return [ddtm_at(float(1.0 / v)) for v in inv]


def _grid(size_wh: tuple[int, int], n: int = 9) -> np.ndarray:
    w, h = size_wh
    xs, ys = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.column_stack([xs.ravel(), ys.ravel()])


def _footprint(H: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    w, h = size_wh
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
    return apply_homography(H, corners)


def homography_deviation_px(
    H: np.ndarray,
    H_ddtm: np.ndarray,
    slave_size_wh: tuple[int, int],
    master_shape: tuple[int, int] | None = None,
) -> float:
    """Largest deviation of a homography from the DDTM, in slave pixels.

    A 9 x 9 grid of slave pixels (corners included) is sent into the master by the DDTM and
    back into the slave by ``H``; the distance to the start point is how far ``H`` reads the
    slave away from where the DDTM does. Only grid points the DDTM puts inside the master
    frame count (``master_shape``; None: all), so a slave with a wider view is judged on the
    part that is registered.

    Returns
    -------
    float
        Maximum deviation (px in the slave); ``inf`` when ``H`` sends a point behind the
        camera.
    """
    q = _grid(slave_size_wh)
    p = apply_homography(H_ddtm, q)
    if master_shape is not None:
        h, w = master_shape
        inside = (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)
        if np.any(inside):
            q, p = q[inside], p[inside]
    back = apply_homography(np.linalg.inv(H), p)
    d = np.linalg.norm(back - q, axis=1)
    return float(np.max(d)) if np.all(np.isfinite(d)) else float("inf")


def homography_plausibility(
    H: np.ndarray,
    H_ddtm: np.ndarray,
    slave_size_wh: tuple[int, int],
    params: PlausibilityParams,
    tolerance: Tolerance,
    master_shape: tuple[int, int] | None = None,
    family: list[np.ndarray] | None = None,
) -> Plausibility:
    """Plausibility of a global slave -> master homography against the DDTM expectation.

    Checks: finite; the warped slave border (its 4 corners) is a convex quadrilateral in
    front of the camera; the homography reads the slave at most ``tolerance`` away from the
    DDTM (:func:`homography_deviation_px`, compared in mm on the canopy); when ``family``
    (the DDTMs of planes across the scene's depth range) is given, it is within
    ``params.max_off_plane_mm`` of at least one of them (the parallax bound alone accepts a
    deviation of the right size in any direction, but depth only moves the slave along the
    parallax direction); the footprint area changes by at most ``max_area_change``.

    Parameters
    ----------
    H, H_ddtm
        3 x 3 slave -> master homographies under test and expected (DDTM).
    slave_size_wh
        Slave image (width, height) px.
    params
        Plausibility parameters.
    tolerance
        Allowed deviation (:func:`deviation_tolerance`).
    master_shape
        Master (H, W): only the part of the slave the DDTM puts in the master is judged.
    family
        DDTM homographies of planes between the nearest and farthest scene depth
        (:func:`ddtm_family`); None skips the off-plane check.

    Returns
    -------
    Plausibility
        Metrics ``deviation_px`` (slave px), ``deviation_mm``, ``tolerance_mm``,
        ``parallax_mm``, ``area_change``, and ``off_plane_mm`` with a family.
    """
    if H is None or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-12:
        return Plausibility(False, "non-finite transform")
    q = _footprint(H, slave_size_wh)
    q0 = _footprint(H_ddtm, slave_size_wh)
    if not np.all(np.isfinite(q)):
        return Plausibility(False, "slave border maps behind the camera")
    dev = homography_deviation_px(H, H_ddtm, slave_size_wh, master_shape)
    dev_mm = dev * tolerance.mm_per_slave_px
    area = abs(cv2.contourArea(q.astype(np.float32)))
    area0 = abs(cv2.contourArea(q0.astype(np.float32)))
    change = abs(area / area0 - 1.0) if area0 > 0 else float("inf")
    metrics = {
        "deviation_px": dev,
        "deviation_mm": dev_mm,
        "tolerance_mm": tolerance.mm,
        "parallax_mm": tolerance.parallax_mm,
        "area_change": change,
    }
    if not cv2.isContourConvex(q.astype(np.float32).reshape(-1, 1, 2)):
        return Plausibility(False, "warped border is not convex (folded homography)", metrics)
    if not dev_mm <= tolerance.mm:
        return Plausibility(
            False,
            f"deviation from DDTM {dev_mm:.1f} mm ({dev:.1f} px) > {tolerance.mm:.1f} mm "
            f"(parallax {tolerance.parallax_mm:.1f} mm)",
            metrics,
        )
    if family:
        off = min(homography_deviation_px(H, Hz, slave_size_wh, master_shape) for Hz in family)
        metrics["off_plane_mm"] = off * tolerance.mm_per_slave_px
        if not metrics["off_plane_mm"] <= params.max_off_plane_mm:
            return Plausibility(
                False,
                f"no plane in the depth range explains it: {metrics['off_plane_mm']:.1f} mm "
                f"off the nearest plane's DDTM > {params.max_off_plane_mm:g} mm",
                metrics,
            )
    if change > params.max_area_change:
        return Plausibility(
            False, f"area_change {change:.3f} > {params.max_area_change:g}", metrics
        )
    return Plausibility(True, "", metrics)


def field_plausibility(
    metrics: dict[str, float], params: PlausibilityParams, tolerance: Tolerance
) -> Plausibility:
    """Plausibility of a B-spline field from its metrics (Jacobian folds, local displacement).

    The local displacement on top of the global part (the DDTM; master px, converted to mm on
    the canopy) legitimately follows the parallax of every depth, but not much more: its 95th
    percentile (``p95_displacement_px``) must stay within ``local_factor x tolerance`` and its
    largest value (``max_displacement_px``, isolated spikes where the metric has no texture)
    within ``local_peak_factor x tolerance``.
    """
    jmin, jmax = metrics.get("min_jacobian", np.nan), metrics.get("max_jacobian", np.nan)
    peak = metrics.get("max_displacement_px", np.nan)
    p95 = metrics.get("p95_displacement_px", peak)
    peak_mm = peak * tolerance.mm_per_master_px
    p95_mm = p95 * tolerance.mm_per_master_px
    allowed = params.local_factor * tolerance.mm
    allowed_peak = params.local_peak_factor * tolerance.mm
    m = {
        "min_jacobian": jmin,
        "max_jacobian": jmax,
        "max_displacement_px": peak,
        "max_displacement_mm": peak_mm,
        "p95_displacement_mm": p95_mm,
        "tolerance_mm": allowed,
    }
    if not np.isfinite(jmin) or jmin < params.min_jacobian:
        return Plausibility(False, f"jacobian min {jmin:.3f} < {params.min_jacobian:g} (fold)", m)
    if jmax > params.max_jacobian:
        return Plausibility(False, f"jacobian max {jmax:.2f} > {params.max_jacobian:g}", m)
    if not p95_mm <= allowed:
        return Plausibility(
            False,
            f"local displacement p95 {p95_mm:.1f} mm ({p95:.1f} px) > {allowed:.1f} mm",
            m,
        )
    if not peak_mm <= allowed_peak:
        return Plausibility(
            False,
            f"local displacement max {peak_mm:.1f} mm ({peak:.1f} px) > {allowed_peak:.1f} mm",
            m,
        )
    return Plausibility(True, "", m)


def plant_mask_error(
    master_mask: np.ndarray, slave_mask: np.ndarray, valid: np.ndarray | None = None
) -> float:
    """Plant-mask error: % of slave plant pixels that are not plant in the master
    (docs/methods/registration.md#plant-mask-error).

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
