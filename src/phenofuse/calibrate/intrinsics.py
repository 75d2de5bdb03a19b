"""Camera and stereo-pair calibration (Zhang 2000; OpenCV), docs/methods/calibration.md.

* :func:`calibrate_intrinsics`: one camera from chessboard images, or from heated-disk
  target images (the only target a thermal camera sees).
* :func:`calibrate_stereo`: the RGB pair from chessboard pairs (``cv2.stereoCalibrate``
  after each camera's own calibration), giving the left -> right pose ``(R, T)`` with
  ``p_right = R @ p_left + T`` (OpenCV convention, camera frames, m).

Images where the target is not found are rejected and named in the result. Rig poses
(``rig.toml``) are relative to the master camera: :func:`right_pose_in_rig` turns the
left -> right pose and the left camera's rig pose into the right camera's rig pose, and
:func:`camera_fields` / :meth:`StereoCalibrationResult.rig_fields` give the
``[cameras.NAME]`` keys (``fx``, ``fy``, ``cx``, ``cy``, ``distortion``, ``position_mm``,
``rotation_deg``, following :mod:`phenofuse.geometry`'s convention).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from phenofuse.calibrate.targets import ChessboardTarget, Target, detect_target
from phenofuse.geometry import rotation_matrix, rotation_to_deg

#: Largest relative standard deviation of fx / fy accepted (OpenCV's estimate).
MAX_FOCAL_SD = 0.01
#: Views all tilted less than this (deg) from fronto-parallel cannot give the focal length.
MIN_TILT_DEG = 10.0


class CalibrationError(ValueError):
    """Calibration impossible; ``reason``: ``too_few_images``, ``count_mismatch``,
    ``size_mismatch``, ``focal_unconstrained``, ... (each command's docstring lists its
    own)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


@dataclass(frozen=True)
class IntrinsicsResult:
    """Calibration of one camera.

    Attributes
    ----------
    K : numpy.ndarray
        3 x 3 intrinsic matrix (px).
    dist : numpy.ndarray
        OpenCV distortion coefficients k1 k2 p1 p2 k3.
    image_size : tuple of int
        (width, height) in px.
    rms_px : float
        OpenCV's RMS reprojection error over all points (px).
    mean_error_px : float
        Mean reprojection distance over all points (px).
    per_image_error_px : dict
        Image name -> mean reprojection distance of its points (px).
    used, rejected : list of str
        Images used; images where the target was not found.
    rvecs, tvecs : list of numpy.ndarray
        Target pose in each used image (Rodrigues vector, m).
    dropped : dict
        Image name -> its RMS reprojection error (px) in the first pass, for the images
        the robust second pass left out (target found, but inconsistent with the rest).
    std_px : dict
        Standard deviations (px) of ``fx``, ``fy``, ``cx``, ``cy`` estimated by
        ``cv2.calibrateCameraExtended`` (residual variance x the inverse normal matrix).
    tilts_deg : dict
        Image name -> angle (deg) between the target's normal and the optical axis.
    image_points : dict
        Image name -> (N, 2) key points used (px), ordered as the target's object points.
    tangential_note : str
        Why ``p1, p2`` were or were not estimated (:func:`tangential_by_bic`; empty when
        the caller decided).
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    mean_error_px: float
    per_image_error_px: dict[str, float]
    used: list[str]
    rejected: list[str]
    rvecs: list[np.ndarray] = field(repr=False, default_factory=list)
    tvecs: list[np.ndarray] = field(repr=False, default_factory=list)
    dropped: dict[str, float] = field(default_factory=dict)
    std_px: dict[str, float] = field(default_factory=dict)
    tilts_deg: dict[str, float] = field(default_factory=dict)
    image_points: dict[str, np.ndarray] = field(repr=False, default_factory=dict)
    tangential_note: str = ""

    def camera_fields(self) -> dict:
        """``[cameras.NAME]`` keys: width, height, fx, fy, cx, cy, distortion."""
        return camera_fields(self.K, self.dist, self.image_size)


def camera_fields(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int]) -> dict:
    """Intrinsic ``rig.toml`` keys from a camera matrix and distortion coefficients.

    Returns
    -------
    dict
        ``width``, ``height`` (px), ``fx``, ``fy``, ``cx``, ``cy`` (px), ``distortion``
        (list of 5 floats, k1 k2 p1 p2 k3).
    """
    d = np.zeros(5)
    flat = np.asarray(dist, float).ravel()
    d[: min(5, flat.size)] = flat[:5]
    return {
        "width": int(image_size[0]),
        "height": int(image_size[1]),
        "fx": float(K[0, 0]),
        "fy": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "distortion": [float(v) for v in d],
    }


def pose_fields(R: np.ndarray, C: np.ndarray) -> dict:
    """``position_mm`` / ``rotation_deg`` keys of a camera whose rig pose is
    ``p_rig = R @ p_cam + C`` (C in m)."""
    return {
        "position_mm": [float(v) for v in np.asarray(C, float) * 1000.0],
        "rotation_deg": [float(v) for v in rotation_to_deg(R)],
    }


def right_pose_in_rig(
    left_R: np.ndarray, left_C: np.ndarray, R: np.ndarray, T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rig pose of the right camera from the left camera's rig pose and the pair's pose.

    Parameters
    ----------
    left_R, left_C
        Left camera pose in the rig: ``p_rig = left_R @ p_left + left_C`` (C in m).
    R, T
        Left -> right pose from stereo calibration: ``p_right = R @ p_left + T`` (T in m).

    Returns
    -------
    tuple of numpy.ndarray
        ``(right_R, right_C)`` with ``p_rig = right_R @ p_right + right_C``.
    """
    left_R = np.asarray(left_R, float)
    R = np.asarray(R, float)
    T = np.asarray(T, float).ravel()
    right_R = left_R @ R.T
    right_C = np.asarray(left_C, float).ravel() - right_R @ T
    return right_R, right_C


def _grey(image: np.ndarray) -> np.ndarray:
    """float32 grey image (RGB averaged by luminance), full bit depth kept."""
    img = np.asarray(image)
    if img.ndim == 3:
        return cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def refine_corners(
    image: np.ndarray,
    corners: np.ndarray,
    pattern_size: tuple[int, int],
    window_frac: float = 0.4,
) -> np.ndarray:
    """Refine chessboard corners with ``cv2.cornerSubPix`` (saddle point of the gradients).

    Each corner's search window has a half-size of ``window_frac`` times the distance to
    its nearest grid neighbour (px, at least 2 px), so the window holds the four squares
    meeting at the corner and no other corner, however the board is foreshortened. On
    area-sampled renders this removes the bias of ``cv2.findChessboardCornersSB`` (its
    corners err systematically with the perspective, which moves the focal length by
    0.4-0.9 % on 320 x 256 images; see docs/stereo.md).

    Parameters
    ----------
    image
        Grey or RGB image, any dtype.
    corners
        (N, 2) corners ordered row by row (``pattern_size`` = corners per row, per column).
    pattern_size
        (columns, rows) of inner corners.
    window_frac
        Half-window as a fraction of the nearest-neighbour spacing.

    Returns
    -------
    numpy.ndarray
        (N, 2) float32 refined corners.
    """
    cols, rows = pattern_size
    pts = np.asarray(corners, np.float32).reshape(rows, cols, 2)
    near = np.full((rows, cols), np.inf)
    dx = np.linalg.norm(np.diff(pts, axis=1), axis=2)  # (rows, cols - 1)
    dy = np.linalg.norm(np.diff(pts, axis=0), axis=2)  # (rows - 1, cols)
    near[:, :-1] = np.minimum(near[:, :-1], dx)
    near[:, 1:] = np.minimum(near[:, 1:], dx)
    near[:-1, :] = np.minimum(near[:-1, :], dy)
    near[1:, :] = np.minimum(near[1:, :], dy)
    half = np.maximum(2, np.floor(window_frac * near)).astype(int).ravel()
    grey = _grey(image)
    flat = pts.reshape(-1, 2).copy()
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    for w in np.unique(half):
        sel = np.flatnonzero(half == w)
        sub = flat[sel].reshape(-1, 1, 2).copy()
        flat[sel] = cv2.cornerSubPix(grey, sub, (int(w), int(w)), (-1, -1), criteria).reshape(-1, 2)
    return flat


def _detect_all(
    images: Sequence[np.ndarray],
    names: Sequence[str],
    target: Target,
    polarity: str,
    window_frac: float | None = 0.4,
) -> tuple[dict[str, np.ndarray], list[str], tuple[int, int]]:
    if len(images) != len(names):
        raise CalibrationError("count_mismatch", f"{len(images)} images but {len(names)} names")
    found: dict[str, np.ndarray] = {}
    rejected: list[str] = []
    size: tuple[int, int] | None = None
    for k, (img, name) in enumerate(zip(images, names, strict=True)):
        if k == 1 and not found and len(images) > 1:
            # the first image lacks the target: is another one there? (a wrong --rows /
            # --cols is told after one image, not after the whole set)
            _refuse_wrong_target(images[:1], names[:1], target, polarity, len(images))
        shape = np.asarray(img).shape[:2]
        if size is None:
            size = (shape[1], shape[0])
        elif (shape[1], shape[0]) != size:
            raise CalibrationError(
                "size_mismatch", f"image {name!r} is {shape[1]}x{shape[0]} px, expected {size}"
            )
        pts = detect_target(img, target, polarity)
        if pts is None:
            rejected.append(name)
            continue
        if isinstance(target, ChessboardTarget) and window_frac:
            pts = refine_corners(img, pts, target.pattern_size, window_frac)
        found[name] = pts
    return found, rejected, size or (0, 0)


#: Images tried before a set where the target is never found is probed for other targets.
PROBE_IMAGES = 3


def describe_target(target: Target) -> str:
    """``10 x 7-square chessboard (--cols 10 --rows 7, 26 mm squares)`` and alike."""
    if isinstance(target, ChessboardTarget):
        return (
            f"{target.squares_x} x {target.squares_y}-square chessboard (--cols "
            f"{target.squares_x} --rows {target.squares_y}, {target.square_mm:g}-mm squares)"
        )
    return f"{target.rows} x {target.cols} disk plate (--rows {target.rows} --cols {target.cols})"


def _wrong_target_message(
    guesses: list, names: Sequence[str], target: Target, polarity: str, total: int
) -> str:
    """The message of a target not found (``guesses``: :func:`guess_target`'s)."""
    tried = ", ".join(names)
    board = isinstance(target, ChessboardTarget)
    if guesses:
        best = guesses[0]
        alts = "; ".join(f"{g.options} ({g.found} of {len(names)})" for g in guesses[:3])
        first = f"the first {len(names)} of {total} images" if len(names) > 1 else "image"
        why = (
            " (--cols / --rows count the board's squares along a row / a column, not inner corners)"
            if board
            else ""
        )
        return (
            f"the {describe_target(target)} is not in {first} {tried}, but another target "
            f"is: {alts}. Give {best.options}{why}"
        )
    if board:
        others = "nor a board one square larger or smaller in either direction or transposed,"
        fix = "--cols / --rows count squares (the thesis board: --cols 10 --rows 7)"
    else:
        others = f"nor {'bright' if polarity == 'dark' else 'dark'} disks, nor another grid,"
        fix = "the thermal camera sees warm disks (--polarity bright), the others dark ones"
    return (
        f"the {describe_target(target)} is found in none of the {total} images, {others} "
        f"in {tried}: is the target in view, whole and in focus? {fix}"
    )


def _refuse_wrong_target(
    images: Sequence[np.ndarray], names: Sequence[str], target: Target, polarity: str, total: int
) -> None:
    """Raise ``wrong_target`` when another target is found in ``images``."""
    from phenofuse.calibrate.targets import guess_target

    guesses = guess_target(list(images), target, polarity)  # type: ignore[arg-type]
    if guesses:
        raise CalibrationError(
            "wrong_target", _wrong_target_message(guesses, names, target, polarity, total)
        )


def _too_few(found, rejected, images, names, target, polarity, needed, what="images") -> None:
    """Raise ``too_few_images`` (``wrong_target`` when another target is found in the
    first rejected images)."""
    from phenofuse.calibrate.targets import guess_target

    probe = [i for i, n in enumerate(names) if n in rejected][:PROBE_IMAGES]
    guesses = guess_target([images[i] for i in probe], target, polarity)
    if not found or guesses:
        msg = _wrong_target_message(
            guesses, [names[i] for i in probe], target, polarity, len(names)
        )
        if found:
            msg = f"target found in {len(found)} {what} only, {needed} needed; {msg}"
        raise CalibrationError("wrong_target" if guesses else "too_few_images", msg)
    raise CalibrationError(
        "too_few_images",
        f"target found in {len(found)} {what}, {needed} needed "
        f"(rejected: {', '.join(rejected) or 'none'})",
    )


def _flags(fix_k3: bool, tangential: bool) -> int:
    flags = 0
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    if not tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def tangential_by_bic(rss_without: float, rss_with: float, n_points: int) -> tuple[bool, str]:
    """Whether the tangential coefficients p1, p2 earn their place (Bayesian information
    criterion).

    ``p1, p2`` trade against the principal point: on a lens without decentring they
    absorb noise and move ``cx, cy`` by pixels at the same residual (measured on the
    simulator's 320 x 256 views: 3.3 px with them, 0.4 px without, RMS 0.131 px both).
    They are kept when ``2 N ln(RSS0 / RSS1) > 2 ln(2 N)`` (two more parameters, ``2 N``
    coordinates of ``N`` points), i.e. when they lower the residual sum of squares by
    more than about ``ln(2 N) / N`` (0.4 % for 18 views of 54 corners).

    Parameters
    ----------
    rss_without, rss_with
        Residual sums of squares (px²) of the fits without and with ``p1, p2``.
    n_points
        Key points over all views.

    Returns
    -------
    tuple
        (keep them, a sentence saying why).
    """
    n_obs = 2 * n_points
    gain = n_obs * math.log(max(rss_without, 1e-300) / max(rss_with, 1e-300))
    need = 2 * math.log(n_obs)
    drop = 100 * (1 - rss_with / rss_without) if rss_without > 0 else 0.0
    if gain > need:
        return True, (
            f"tangential p1 p2 estimated: they lower the squared residuals by {drop:.2f} % "
            f"(BIC needs {100 * (1 - math.exp(-need / n_obs)):.2f} %)"
        )
    return False, (
        f"tangential p1 p2 fixed at 0: they lower the squared residuals by only "
        f"{drop:.2f} % (BIC needs {100 * (1 - math.exp(-need / n_obs)):.2f} %) and would "
        "move the principal point instead"
    )


def _per_view_errors(obj, img, rvecs, tvecs, K, dist) -> list[np.ndarray]:
    out = []
    for o, p, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        out.append(np.linalg.norm(proj.reshape(-1, 2) - p.reshape(-1, 2), axis=1))
    return out


def _view_rms(errs: list[np.ndarray]) -> np.ndarray:
    return np.array([float(np.sqrt(np.mean(e**2))) for e in errs])


def view_tilts_deg(rvecs: Sequence[np.ndarray]) -> np.ndarray:
    """Angle (deg) between each view's target normal and the camera's optical axis."""
    out = []
    for r in rvecs:
        R, _ = cv2.Rodrigues(np.asarray(r, float).reshape(3, 1))
        out.append(float(np.degrees(np.arccos(np.clip(abs(R[2, 2]), 0.0, 1.0)))))
    return np.array(out)


def plane_tilts_deg(obj: Sequence[np.ndarray], img: Sequence[np.ndarray]) -> np.ndarray:
    """Tilt (deg) of a planar target in each view, without the intrinsics.

    The plane-to-image homography's Jacobian at the target's centroid foreshortens the
    plane by ``cos θ`` across the tilt axis: ``θ = arccos(σ₂ / σ₁)`` of its singular
    values (``θ`` is the angle between the plane's normal and the viewing ray). Unlike the
    tilts of the fitted poses (:func:`view_tilts_deg`) it does not depend on a focal length
    that the views may not constrain (a facing series fitted at fx 2950 for 270 shows
    poses tilted by tens of degrees).

    Parameters
    ----------
    obj
        Per view, N x 3 (or N x 1 x 3) target points (m, z = 0).
    img
        Per view, the N x 2 (or N x 1 x 2) image points (px).
    """
    out = []
    for o, p in zip(obj, img, strict=True):
        xy = np.asarray(o, np.float64).reshape(-1, 3)[:, :2]
        uv = np.asarray(p, np.float64).reshape(-1, 2)
        H, _ = cv2.findHomography(xy, uv, 0)
        if H is None:
            out.append(float("nan"))
            continue
        X, Y = xy.mean(axis=0)
        w = H[2, 0] * X + H[2, 1] * Y + H[2, 2]
        u = (H[0, 0] * X + H[0, 1] * Y + H[0, 2]) / w
        v = (H[1, 0] * X + H[1, 1] * Y + H[1, 2]) / w
        J = (
            np.array(
                [
                    [H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]],
                    [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]],
                ]
            )
            / w
        )
        s1, s2 = np.linalg.svd(J, compute_uv=False)
        out.append(float(np.degrees(np.arccos(np.clip(s2 / s1, 0.0, 1.0)))))
    return np.array(out)


def check_focal_constrained(
    K: np.ndarray,
    std: np.ndarray,
    tilts_deg: np.ndarray,
    camera: str = "the camera",
    max_sd: float | None = MAX_FOCAL_SD,
) -> None:
    """Refuse a calibration whose views do not constrain the focal length.

    Zhang's method needs views of the plane at different orientations: a plane facing the
    camera at distance ``z`` images alike through a focal ``f`` at ``z`` and ``2f`` at
    ``2z``, so fronto-parallel views leave ``f`` to the lens distortion and the noise (the
    issue's thermal camera from the facing disk series: fx 1576 for 270, a 0.08-px error).
    Two tests: the views' tilts (a calibration whose views are all within
    :data:`MIN_TILT_DEG` of fronto-parallel is refused whatever its numbers say: the
    optimiser may settle where an absurd distortion mimics the perspective, fx 2317 ± 1 px
    for a true 540 on 7 facing views of the disk plate), then OpenCV's standard deviation
    of fx and fy, relative to them.

    Parameters
    ----------
    K
        Camera matrix (px).
    std
        ``stdDeviationsIntrinsics`` of ``cv2.calibrateCameraExtended`` (fx, fy, cx, cy, ...).
    tilts_deg
        Tilt of the target in each view (:func:`plane_tilts_deg`, independent of ``K``).
    camera
        Name used in the message.
    max_sd
        Largest relative standard deviation accepted (None: no check).

    Raises
    ------
    CalibrationError
        ``focal_unconstrained``, with the views' tilts and the fix.
    """
    if max_sd is None:
        return
    sd = np.asarray(std, float).ravel()
    rel = max(sd[0] / abs(K[0, 0]), sd[1] / abs(K[1, 1]))
    tilts = np.asarray(tilts_deg, float)
    facing = bool(tilts.size) and float(tilts.max()) < MIN_TILT_DEG
    if not facing and np.isfinite(rel) and rel <= max_sd:
        return
    why = (
        f"every view is within {tilts.max():.0f}° of facing the camera (tilts "
        f"{tilts.min():.0f}-{tilts.max():.0f}°), and a plane facing the camera cannot tell "
        "the focal length from its distance"
        if facing
        else f"the views' tilts ({tilts.min():.0f}-{tilts.max():.0f}°) and positions do "
        "not pin it down"
    )
    raise CalibrationError(
        "focal_unconstrained",
        f"{camera}: fx {K[0, 0]:.1f} ± {sd[0]:.1f} px, fy {K[1, 1]:.1f} ± {sd[1]:.1f} px "
        f"(standard deviation {100 * rel:.1f} %; at most {100 * max_sd:.0f} % and a view "
        f"tilted by {MIN_TILT_DEG:.0f}° or more needed): {why}. Fix: image "
        "the target tilted by 20-40° about both axes in 10 or more views, placed in turn at "
        "the centre, corners and edges of the image (docs/calibration.md; the simulator's "
        "calibration/disks_tilted for the thermal camera). Nothing was written",
    )


def calibrate_intrinsics(
    images: Sequence[np.ndarray],
    names: Sequence[str],
    target: Target,
    polarity: Literal["dark", "bright"] = "dark",
    fix_k3: bool = True,
    tangential: bool | None = None,
    min_images: int = 3,
    window_frac: float | None = 0.4,
    max_view_error_ratio: float | None = 2.5,
    max_focal_sd: float | None = MAX_FOCAL_SD,
    camera: str = "the camera",
) -> IntrinsicsResult:
    """Intrinsics and distortion of one camera from images of a planar target.

    Zhang's method (``cv2.calibrateCamera``) on chessboard corners refined by
    :func:`refine_corners`, or on disk centroids. A robust second pass drops the images
    whose RMS reprojection error exceeds ``max_view_error_ratio`` times the median image's
    (a blurred or moved frame, a misdetected corner) and calibrates again on the rest.

    Parameters
    ----------
    images
        Grey, RGB or thermal images (any dtype), all the same size.
    names
        One name per image (reported in rejections and per-image errors).
    target
        :class:`~phenofuse.calibrate.targets.ChessboardTarget` or
        :class:`~phenofuse.calibrate.targets.DiskTarget`.
    polarity
        Disk target only: ``"dark"`` disks (visible, NIR) or ``"bright"`` (thermal).
    fix_k3
        Keep the 6th-order radial coefficient at 0 (stable with few or small targets).
    tangential
        Estimate the tangential coefficients p1, p2: True, False, or None (default) to
        decide by :func:`tangential_by_bic` on the final views.
    min_images
        Fewest images with a detected target (also the fewest the second pass keeps).
    window_frac
        Chessboard only: :func:`refine_corners` half-window as a fraction of the corner
        spacing; None keeps the detector's corners.
    max_view_error_ratio
        Second-pass threshold (ratio to the median image RMS error); None: one pass.
    max_focal_sd
        Largest relative standard deviation of fx and fy (default 1 %): above it the views
        do not constrain the focal length (:func:`check_focal_constrained`); None: no check.
    camera
        Camera name for the messages.

    Returns
    -------
    IntrinsicsResult

    Raises
    ------
    CalibrationError
        ``too_few_images``, ``wrong_target`` (the first image, or the rejected ones, show
        another target: its options named), ``count_mismatch``, ``size_mismatch`` or
        ``focal_unconstrained``.
    """
    found, rejected, size = _detect_all(images, names, target, polarity, window_frac)
    if len(found) < min_images:
        _too_few(found, rejected, images, names, target, polarity, min_images)
    flags = _flags(fix_k3, bool(tangential))
    used = list(found)
    dropped: dict[str, float] = {}
    for second in (False, True):
        obj = [target.object_points().reshape(-1, 1, 3) for _ in used]
        img = [found[n].reshape(-1, 1, 2) for n in used]
        out = cv2.calibrateCameraExtended(obj, img, size, None, None, flags=flags)
        rms, K, dist, rvecs, tvecs, std = out[:6]
        errs = _per_view_errors(obj, img, rvecs, tvecs, K, dist)
        if second or not max_view_error_ratio:
            break
        view = _view_rms(errs)
        bad = view > max_view_error_ratio * float(np.median(view))
        if not bad.any() or len(used) - int(bad.sum()) < min_images:
            break
        dropped = {n: float(e) for n, e, b in zip(used, view, bad, strict=True) if b}
        used = [n for n, b in zip(used, bad, strict=True) if not b]
    tangential_note = ""
    if tangential is None:
        n_pts = sum(len(i) for i in img)
        alt = cv2.calibrateCameraExtended(
            obj, img, size, None, None, flags=_flags(fix_k3, True)
        )  # fmt: skip
        keep, tangential_note = tangential_by_bic(rms**2 * n_pts, alt[0] ** 2 * n_pts, n_pts)
        if keep:
            rms, K, dist, rvecs, tvecs, std = alt[:6]
            errs = _per_view_errors(obj, img, rvecs, tvecs, K, dist)
    tilts = view_tilts_deg(rvecs)
    check_focal_constrained(K, std, plane_tilts_deg(obj, img), camera, max_focal_sd)
    sd = np.asarray(std, float).ravel()
    return IntrinsicsResult(
        K=K,
        dist=dist.ravel(),
        image_size=size,
        rms_px=float(rms),
        mean_error_px=float(np.mean(np.concatenate(errs))),
        per_image_error_px={n: float(e.mean()) for n, e in zip(used, errs, strict=True)},
        used=used,
        rejected=rejected,
        rvecs=[np.asarray(r).ravel() for r in rvecs],
        tvecs=[np.asarray(t).ravel() for t in tvecs],
        dropped=dropped,
        std_px={k: float(v) for k, v in zip(("fx", "fy", "cx", "cy"), sd[:4], strict=True)},
        tilts_deg={n: float(a) for n, a in zip(used, tilts, strict=True)},
        image_points={n: found[n] for n in used},
        tangential_note=tangential_note,
    )


@dataclass(frozen=True)
class StereoCalibrationResult:
    """Calibration of a stereo pair.

    Attributes
    ----------
    left, right : IntrinsicsResult
        Each camera's intrinsics (refined by the joint calibration) and per-image errors.
    R, T : numpy.ndarray
        Left -> right pose: ``p_right = R @ p_left + T`` (T in m).
    baseline_m : float
        ``|T|`` (m).
    rms_px : float
        RMS reprojection error of the joint calibration (px).
    mean_error_px : dict
        ``{"left": ..., "right": ...}`` mean reprojection distance (px).
    per_image_error_px : dict
        Pair name -> ``{"left": ..., "right": ...}`` RMS reprojection error (px).
    used, rejected : list of str
        Pairs used; pairs where the board was not found in one or both images.
    """

    left: IntrinsicsResult
    right: IntrinsicsResult
    R: np.ndarray
    T: np.ndarray
    baseline_m: float
    rms_px: float
    mean_error_px: dict[str, float]
    per_image_error_px: dict[str, dict[str, float]]
    used: list[str]
    rejected: list[str]

    def right_pose(
        self, left_R: np.ndarray | None = None, left_C: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Right camera's rig pose given the left camera's (identity / origin by default)."""
        left_R = np.eye(3) if left_R is None else left_R
        left_C = np.zeros(3) if left_C is None else left_C
        return right_pose_in_rig(left_R, left_C, self.R, self.T)

    def rig_fields(
        self,
        left_position_mm: Sequence[float] = (0.0, 0.0, 0.0),
        left_rotation_deg: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> dict[str, dict]:
        """``[cameras.NAME]`` keys of both cameras.

        Parameters
        ----------
        left_position_mm, left_rotation_deg
            The left camera's pose relative to the master camera (rig frame), e.g. from the
            DDTM / registration calibration; the right camera's pose follows from (R, T).

        Returns
        -------
        dict
            ``{"left": {...}, "right": {...}}`` each with width, height, fx, fy, cx, cy,
            distortion, position_mm, rotation_deg.
        """
        lR = rotation_matrix(list(left_rotation_deg))
        lC = np.asarray(left_position_mm, float) / 1000.0
        rR, rC = right_pose_in_rig(lR, lC, self.R, self.T)
        return {
            "left": {**self.left.camera_fields(), **pose_fields(lR, lC)},
            "right": {**self.right.camera_fields(), **pose_fields(rR, rC)},
        }


def calibrate_stereo(
    left_images: Sequence[np.ndarray],
    right_images: Sequence[np.ndarray],
    names: Sequence[str],
    board: ChessboardTarget,
    fix_k3: bool = True,
    tangential: bool | None = None,
    min_pairs: int = 3,
    max_focal_sd: float | None = MAX_FOCAL_SD,
) -> StereoCalibrationResult:
    """Calibrate a stereo pair from simultaneous chessboard images.

    Each camera is calibrated alone (:func:`calibrate_intrinsics` on the pairs where both
    views show the board), then ``cv2.stereoCalibrate`` refines both cameras' intrinsics
    and estimates the left -> right pose.

    Parameters
    ----------
    left_images, right_images
        Images of the two cameras, same order.
    names
        One name per pair.
    board
        The chessboard.
    fix_k3, tangential
        See :func:`calibrate_intrinsics`.
    min_pairs
        Fewest pairs with the board found in both views.
    max_focal_sd
        See :func:`calibrate_intrinsics` (checked on each camera's own calibration).

    Returns
    -------
    StereoCalibrationResult

    Raises
    ------
    CalibrationError
        ``too_few_images``, ``wrong_target``, ``count_mismatch``, ``size_mismatch`` or
        ``focal_unconstrained``.
    """
    if not (len(left_images) == len(right_images) == len(names)):
        raise CalibrationError(
            "count_mismatch",
            f"{len(left_images)} left, {len(right_images)} right images, {len(names)} names",
        )
    fl, rej_l, size_l = _detect_all(left_images, names, board, "dark")
    fr, rej_r, size_r = _detect_all(right_images, names, board, "dark")
    if size_l != size_r:
        raise CalibrationError("size_mismatch", f"left images {size_l}, right images {size_r}")
    used = [n for n in names if n in fl and n in fr]
    rejected = [n for n in names if n not in used]
    if not fl:
        _too_few(fl, rej_l, left_images, names, board, "dark", min_pairs)
    if not fr:
        _too_few(fr, rej_r, right_images, names, board, "dark", min_pairs)
    if len(used) < min_pairs:
        raise CalibrationError(
            "too_few_images",
            f"board found in both views of {len(used)} pairs, {min_pairs} needed "
            f"(rejected: {', '.join(rejected) or 'none'})",
        )
    obj = [board.object_points().reshape(-1, 1, 3) for _ in used]
    pl = [fl[n].reshape(-1, 1, 2) for n in used]
    pr = [fr[n].reshape(-1, 1, 2) for n in used]
    notes = {}
    if tangential is None:  # p1 p2 for both cameras if either camera's BIC asks for them
        n_pts = sum(len(p) for p in pl)
        keep = False
        for pts, cam in ((pl, "left"), (pr, "right")):
            rss = [
                cv2.calibrateCamera(obj, pts, size_l, None, None, flags=_flags(fix_k3, t))[0]
                ** 2 * n_pts
                for t in (False, True)
            ]  # fmt: skip
            k, notes[cam] = tangential_by_bic(rss[0], rss[1], n_pts)
            keep |= k
        tangential = keep
    flags = _flags(fix_k3, tangential)
    alone = []
    for pts, cam in ((pl, "left camera"), (pr, "right camera")):
        out = cv2.calibrateCameraExtended(obj, pts, size_l, None, None, flags=flags)
        check_focal_constrained(out[1], out[5], plane_tilts_deg(obj, pts), cam, max_focal_sd)
        alone.append(out)
    K1, d1, K2, d2 = alone[0][1], alone[0][2], alone[1][1], alone[1][2]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
    out = cv2.stereoCalibrateExtended(
        obj,
        pl,
        pr,
        K1,
        d1,
        K2,
        d2,
        size_l,
        None,
        None,
        flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS,
        criteria=criteria,
    )
    rms, K1, d1, K2, d2, R, T = out[:7]
    rvecs, tvecs, per_view = out[9], out[10], out[11]
    # per-camera errors with the refined intrinsics; right poses follow from (R, T)
    err_l = _per_view_errors(obj, pl, rvecs, tvecs, K1, d1)
    rv_r, tv_r = [], []
    for r, t in zip(rvecs, tvecs, strict=True):
        Rb, _ = cv2.Rodrigues(r)
        rv_r.append(cv2.Rodrigues(R @ Rb)[0])
        tv_r.append(R @ np.asarray(t).reshape(3, 1) + T.reshape(3, 1))
    err_r = _per_view_errors(obj, pr, rv_r, tv_r, K2, d2)

    def result(K, d, errs, rv, tv, rej, pts, note):
        return IntrinsicsResult(
            K=K,
            dist=np.asarray(d).ravel(),
            image_size=size_l,
            rms_px=float(np.sqrt(np.mean(np.concatenate(errs) ** 2))),
            mean_error_px=float(np.mean(np.concatenate(errs))),
            per_image_error_px={n: float(e.mean()) for n, e in zip(used, errs, strict=True)},
            used=used,
            rejected=rej,
            rvecs=[np.asarray(v).ravel() for v in rv],
            tvecs=[np.asarray(v).ravel() for v in tv],
            image_points={n: pts[n] for n in used},
            tangential_note=note,
        )

    per_view = np.asarray(per_view).reshape(len(used), 2)
    return StereoCalibrationResult(
        left=result(K1, d1, err_l, rvecs, tvecs, rej_l, fl, notes.get("left", "")),
        right=result(K2, d2, err_r, rv_r, tv_r, rej_r, fr, notes.get("right", "")),
        R=np.asarray(R, float),
        T=np.asarray(T, float).ravel(),
        baseline_m=float(np.linalg.norm(T)),
        rms_px=float(rms),
        mean_error_px={
            "left": float(np.mean(np.concatenate(err_l))),
            "right": float(np.mean(np.concatenate(err_r))),
        },
        per_image_error_px={
            n: {"left": float(per_view[i, 0]), "right": float(per_view[i, 1])}
            for i, n in enumerate(used)
        },
        used=used,
        rejected=rejected,
    )
