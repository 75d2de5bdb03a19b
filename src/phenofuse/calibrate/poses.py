"""Rig poses: each slave camera's pose relative to the master
(docs/methods/calibration.md#rig-poses).

Two routes fill ``position_mm`` / ``rotation_deg`` of ``[cameras.NAME]`` in ``rig.toml``:

* **target** (:func:`fit_relative_pose`): the same planar target (chessboard, or the
  heated-disk plate, which the thermal camera sees too) imaged by the master and the slave
  at the same instant in several views. Per view the target's pose is found in both
  cameras (``cv2.solvePnP``, calibrated intrinsics), giving one relative pose per view;
  their robust average (geodesic L1 mean of the rotations, median of the translations)
  starts a joint least-squares fit of the relative pose and of every view's target pose
  to all key points of both cameras (the target pose shared by the two cameras); views
  whose reprojection error stands out are dropped and the fit repeated. The result is
  refused (:class:`~phenofuse.calibrate.intrinsics.CalibrationError`) with too few common
  views, an implausible residual, too many dropped views or a pose the views do not
  constrain (formal standard deviation over the bars).
* **captures** (:func:`fit_pose_from_matches`): no target; key points matched between the
  master and the slave over several canopy captures at different distances, with the
  distance of each capture known (:mod:`phenofuse.calibrate.cli_poses`).

Pose convention (:mod:`phenofuse.geometry`): ``(R, t)`` of a slave relative to the master
is ``p_master = R @ p_slave + t`` (camera frames, m); the rig pose follows from the
master's (:func:`rig_pose`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from phenofuse.calibrate.intrinsics import CalibrationError, pose_fields
from phenofuse.geometry import PinholeCamera, rotation_matrix

__all__ = [
    "MatchSet",
    "PoseFitParams",
    "PoseResult",
    "average_rotations",
    "board_pose",
    "fit_pose_from_matches",
    "fit_relative_pose",
    "rig_pose",
    "rotation_angle_deg",
]


@dataclass(frozen=True)
class PoseFitParams:
    """Acceptance rules of a pose fit (docs/methods/calibration.md#rig-poses).

    Attributes
    ----------
    min_views : int
        Fewest views with the target found in both cameras (4: with one inconsistent view
        the median and the second pass still rest on three).
    max_rms_px : float
        Largest RMS reprojection error (px) of either camera in the joint fit. Key points
        are found to ~0.1 px (simulator: 0.07-0.19 px RMS disk centroids, thesis
        calibrations 0.11-0.4 px); a pair of images that are not simultaneous, a wrong
        intrinsic calibration or a renumbered target gives several px.
    view_error_ratio : float
        Second pass: a view whose RMS error (the worse of its two cameras) exceeds this
        multiple of the median view's is dropped and the pose fitted again.
    max_dropped_fraction : float
        Largest share of the views the second pass may drop; more means the views disagree
        (images not simultaneous, the rig moved during the series).
    max_sigma_mm : float
        Largest formal standard deviation of a lateral (x, y) position component (mm).
        1 mm moves a slave pixel by 1 mm on the canopy, an eighth of the registration's
        calibration budget (``[registration.plausibility] max_deviation_mm`` = 8 mm).
    max_sigma_axial_mm : float
        Largest formal standard deviation of the position along the optical axis (z, mm);
        a plane target constrains it through the magnification only, and a 5-mm error
        changes the magnification at 1.5 m by 0.3 %.
    max_sigma_deg : float
        Largest formal standard deviation of a rotation component (deg); 0.1° moves the
        slave by 2.6 mm on a canopy 1.5 m away.
    """

    min_views: int = 4
    max_rms_px: float = 1.0
    view_error_ratio: float = 2.5
    max_dropped_fraction: float = 0.25
    max_sigma_mm: float = 1.0
    max_sigma_axial_mm: float = 5.0
    max_sigma_deg: float = 0.1


@dataclass(frozen=True)
class PoseResult:
    """Pose of one slave relative to the master.

    Attributes
    ----------
    camera, master : str
        Slave and master names.
    R : numpy.ndarray
        3 x 3 rotation, ``p_master = R @ p_slave + t``.
    t : numpy.ndarray
        Slave centre in the master frame (m).
    views : list of str
        Views used by the final fit.
    dropped : dict
        View -> its RMS error (px, worse camera) for the views the second pass dropped.
    missing : list of str
        Views where the target was not found in the master, the slave or both.
    rms_master_px, rms_slave_px : float
        RMS reprojection error of each camera's key points in the joint fit (px).
    rms_slave_mm : float
        The slave's residual on the target: RMS of ``error_px x depth / focal`` (mm).
    per_view_px : dict
        View -> (master, slave) RMS reprojection error (px).
    sigma_position_mm : numpy.ndarray
        Formal standard deviation of ``t`` (x, y, z, mm): inverse normal matrix of the fit
        scaled by its residual variance.
    sigma_rotation_deg : numpy.ndarray
        Formal standard deviation of the rotation vector (about x, y, z, deg).
    single_view_spread_deg, single_view_spread_mm : float
        Median deviation of the one-view relative poses (two independent PnP solutions)
        from their robust average: how much the joint fit improves on a single view.
    distance_range_m : tuple of float
        Nearest and farthest target distance from the master (m).
    method : str
        ``"target"`` or ``"captures"``.
    """

    camera: str
    master: str
    R: np.ndarray
    t: np.ndarray
    views: list[str]
    dropped: dict[str, float]
    missing: list[str]
    rms_master_px: float
    rms_slave_px: float
    rms_slave_mm: float
    per_view_px: dict[str, tuple[float, float]]
    sigma_position_mm: np.ndarray
    sigma_rotation_deg: np.ndarray
    single_view_spread_deg: float = float("nan")
    single_view_spread_mm: float = float("nan")
    distance_range_m: tuple[float, float] = (float("nan"), float("nan"))
    method: str = "target"
    notes: list[str] = field(default_factory=list)

    def rig_fields(
        self,
        master_position_mm: Sequence[float] = (0.0, 0.0, 0.0),
        master_rotation_deg: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> dict:
        """``position_mm`` / ``rotation_deg`` of the slave given the master's rig pose."""
        R_s, C_s = rig_pose(
            rotation_matrix(list(master_rotation_deg)),
            np.asarray(master_position_mm, float) / 1000.0,
            self.R,
            self.t,
        )
        return pose_fields(R_s, C_s)


# ------------------------------------------------------------------------------ helpers
def rig_pose(
    master_R: np.ndarray, master_C: np.ndarray, R: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rig pose of a slave from the master's rig pose and the slave -> master pose.

    Parameters
    ----------
    master_R, master_C
        Master pose in the rig: ``p_rig = master_R @ p_master + master_C`` (m).
    R, t
        Slave -> master: ``p_master = R @ p_slave + t`` (m).

    Returns
    -------
    tuple of numpy.ndarray
        ``(R_s, C_s)`` with ``p_rig = R_s @ p_slave + C_s`` (m).
    """
    master_R = np.asarray(master_R, float)
    return master_R @ R, master_R @ np.asarray(t, float).ravel() + np.asarray(master_C, float)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix (deg)."""
    c = (np.trace(np.asarray(R, float)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def average_rotations(rotations: Sequence[np.ndarray], iterations: int = 100) -> np.ndarray:
    """Robust mean of rotations: the geodesic L1 mean (Weiszfeld iterations on SO(3),
    Hartley et al. 2011), started at the chordal L2 mean.

    Parameters
    ----------
    rotations
        3 x 3 rotation matrices.
    iterations
        Most Weiszfeld steps.

    Returns
    -------
    numpy.ndarray
        3 x 3 rotation minimising the sum of geodesic distances (an outlier pulls it
        by a bounded amount, unlike the arithmetic mean).
    """
    Rs = [np.asarray(r, float) for r in rotations]
    if not Rs:
        raise ValueError("no rotation to average")
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    for _ in range(iterations):
        v = np.array([cv2.Rodrigues(Ri @ R.T)[0].ravel() for Ri in Rs])
        n = np.linalg.norm(v, axis=1)
        w = 1.0 / np.maximum(n, 1e-12)
        step = (w[:, None] * v).sum(0) / w.sum()
        R = cv2.Rodrigues(step.reshape(3, 1))[0] @ R
        if np.linalg.norm(step) < 1e-12:
            break
    return R


def board_pose(
    obj: np.ndarray, pts: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a planar target in a camera frame: ``p_cam = R @ X + t`` (m).

    ``cv2.solvePnP`` with IPPE (planar, both solutions considered) refined by Levenberg-
    Marquardt (``SOLVEPNP_ITERATIVE`` from the IPPE guess), with the camera's intrinsics
    and distortion.

    Parameters
    ----------
    obj
        N x 3 target points (m, z = 0).
    pts
        N x 2 image points (px), same order.
    cam
        The calibrated camera.
    """
    o = np.asarray(obj, np.float64).reshape(-1, 3)
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    ok, rv, tv = cv2.solvePnP(o, p, cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rv, tv = cv2.solvePnP(o, p, cam.K, cam.dist)
    ok, rv, tv = cv2.solvePnP(o, p, cam.K, cam.dist, rv, tv, True, cv2.SOLVEPNP_ITERATIVE)
    return cv2.Rodrigues(rv)[0], tv.ravel()


def _project(cam: PinholeCamera, pts_cam: np.ndarray) -> np.ndarray:
    """Camera-frame points (N x 3, m) -> pixels (N x 2), with the camera's distortion."""
    uv, _ = cv2.projectPoints(
        np.ascontiguousarray(pts_cam, np.float64).reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        cam.K,
        cam.dist,
    )
    return uv.reshape(-1, 2)


def _rot(v: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(v, np.float64).reshape(3, 1))[0]


def _rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, np.float64))[0].ravel()


# ------------------------------------------------------------------------------ target
@dataclass
class _Joint:
    R: np.ndarray
    t: np.ndarray
    boards: list[tuple[np.ndarray, np.ndarray]]
    res_m: list[np.ndarray]  # per view, N x 2 px
    res_s: list[np.ndarray]
    depth_s: list[np.ndarray]  # per view, N slave depths (m)
    cov6: np.ndarray


def _joint_residuals(
    X: np.ndarray,
    um: Sequence[np.ndarray],
    us: Sequence[np.ndarray],
    master: PinholeCamera,
    slave: PinholeCamera,
    x: np.ndarray,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Reprojection errors (px) of both cameras and slave depths (m) for the parameter
    vector ``x`` = relative pose (rotation vector, t in m) then each view's target pose in
    the master frame (rotation vector, translation m)."""
    R, t = _rot(x[:3]), x[3:6]
    out_m, out_s, depth = [], [], []
    for k in range(len(um)):
        B, b = _rot(x[6 + 6 * k : 9 + 6 * k]), x[9 + 6 * k : 12 + 6 * k]
        p_m = X @ B.T + b
        p_s = (p_m - t) @ R  # R^T (p_m - t) for row vectors
        out_m.append(_project(master, p_m) - um[k])
        out_s.append(_project(slave, p_s) - us[k])
        depth.append(p_s[:, 2])
    return out_m, out_s, depth


def _covariance(
    X: np.ndarray,
    um: Sequence[np.ndarray],
    us: Sequence[np.ndarray],
    master: PinholeCamera,
    slave: PinholeCamera,
    x: np.ndarray,
) -> np.ndarray:
    """Covariance of the relative pose (6 x 6: rotation vector rad, t m) at the optimum:
    ``s^2 (J^T J)^-1`` restricted to the pose, J by central differences (each target-pose
    component perturbed in every view at once: a view's target pose moves only its own
    residuals), ``s^2`` the residual variance."""

    def flat(v):
        a, b, _ = _joint_residuals(X, um, us, master, slave, v)
        return np.concatenate(
            [np.concatenate([p.ravel(), q.ravel()]) for p, q in zip(a, b, strict=True)]
        )

    V = len(um)
    rows = 4 * len(X)
    f0 = flat(x)
    J = np.zeros((f0.size, x.size))
    steps = [1e-6] * 3 + [1e-6] * 3
    for j in range(6):
        dx = np.zeros_like(x)
        dx[j] = steps[j]
        J[:, j] = (flat(x + dx) - flat(x - dx)) / (2 * steps[j])
    for j in range(6):
        dx = np.zeros_like(x)
        dx[6 + j :: 6] = 1e-6
        diff = (flat(x + dx) - flat(x - dx)) / 2e-6
        for k in range(V):
            J[k * rows : (k + 1) * rows, 6 + 6 * k + j] = diff[k * rows : (k + 1) * rows]
    dof = max(1, J.shape[0] - J.shape[1])
    s2 = float(f0 @ f0) / dof
    try:
        return np.linalg.inv(J.T @ J)[:6, :6] * s2
    except np.linalg.LinAlgError:
        return np.full((6, 6), np.inf)


def _joint_fit(
    obj: np.ndarray,
    pm: Sequence[np.ndarray],
    ps: Sequence[np.ndarray],
    master: PinholeCamera,
    slave: PinholeCamera,
    R0: np.ndarray,
    t0: np.ndarray,
) -> _Joint:
    """Joint fit of the relative pose and every view's target pose (in the master frame) to
    both cameras' key points: ``cv2.stereoCalibrateExtended`` with the intrinsics fixed,
    started at ``(R0, t0)`` (Levenberg-Marquardt on the reprojection errors, px)."""
    X = np.asarray(obj, float).reshape(-1, 3)
    um = [np.asarray(p, float).reshape(-1, 2) for p in pm]
    us = [np.asarray(p, float).reshape(-1, 2) for p in ps]
    objs = [X.astype(np.float32).reshape(-1, 1, 3) for _ in um]
    # OpenCV's pose maps camera 1 (master) into camera 2 (slave): p_s = Rc p_m + Tc
    Rc = np.ascontiguousarray(R0.T)
    Tc = np.ascontiguousarray((-R0.T @ np.asarray(t0, float)).reshape(3, 1))
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-12)
    out = cv2.stereoCalibrateExtended(
        objs,
        [u.astype(np.float32).reshape(-1, 1, 2) for u in um],
        [u.astype(np.float32).reshape(-1, 1, 2) for u in us],
        master.K,
        master.dist,
        slave.K,
        slave.dist,
        (master.width, master.height),
        Rc,
        Tc,
        flags=cv2.CALIB_FIX_INTRINSIC | cv2.CALIB_USE_EXTRINSIC_GUESS,
        criteria=criteria,
    )
    Rc, Tc, rvecs, tvecs = out[5], out[6], out[9], out[10]
    R = np.asarray(Rc, float).T
    t = -R @ np.asarray(Tc, float).ravel()
    x = np.concatenate(
        [_rvec(R), t]
        + [np.concatenate([np.ravel(r), np.ravel(tv)]) for r, tv in zip(rvecs, tvecs, strict=True)]
    )
    res_m, res_s, depth = _joint_residuals(X, um, us, master, slave, x)
    boards = [(_rot(np.ravel(r)), np.ravel(tv)) for r, tv in zip(rvecs, tvecs, strict=True)]
    return _Joint(R, t, boards, res_m, res_s, depth, _covariance(X, um, us, master, slave, x))


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.asarray(a) ** 2, axis=-1))))


def fit_relative_pose(
    obj: np.ndarray,
    master_points: Mapping[str, np.ndarray | None],
    slave_points: Mapping[str, np.ndarray | None],
    master: PinholeCamera,
    slave: PinholeCamera,
    params: PoseFitParams | None = None,
) -> PoseResult:
    """Pose of ``slave`` relative to ``master`` from simultaneous views of a planar target.

    Parameters
    ----------
    obj
        N x 3 target points (m, z = 0), e.g. ``ChessboardTarget.object_points()``.
    master_points, slave_points
        View name -> N x 2 key points (px, ordered as ``obj``) or None where the target
        was not found. A view name must mean the same instant in both cameras.
    master, slave
        The two cameras with their calibrated intrinsics and distortion (their poses are
        not used).
    params
        Acceptance rules.

    Returns
    -------
    PoseResult

    Raises
    ------
    CalibrationError
        ``too_few_views``, ``implausible_residual``, ``inconsistent_views`` or
        ``ill_conditioned``; the message names the slave and what to do.
    """
    p = params or PoseFitParams()
    name = slave.name
    common = sorted(
        v
        for v in set(master_points) & set(slave_points)
        if master_points[v] is not None and slave_points[v] is not None
    )
    missing = sorted((set(master_points) | set(slave_points)) - set(common))
    if len(common) < p.min_views:
        n_m = sum(v is not None for v in master_points.values())
        n_s = sum(v is not None for v in slave_points.values())
        raise CalibrationError(
            "too_few_views",
            f"{name}: target found in {n_m} of {len(master_points)} {master.name} images and "
            f"{n_s} of {len(slave_points)} {name} images, in both in {len(common)} views, "
            f"{p.min_views} needed (views without it: {', '.join(missing) or 'none'}); "
            f"check the target options (--target, --rows, --cols) or image the target in "
            f"more simultaneous views",
        )
    o = np.asarray(obj, float).reshape(-1, 3)
    # one relative pose per view from two independent PnP solutions, robustly averaged
    rel_R, rel_t = [], []
    for v in common:
        Bm, bm = board_pose(o, master_points[v], master)
        Bs, bs = board_pose(o, slave_points[v], slave)
        R_v = Bm @ Bs.T  # p_m = Bm X + bm, p_s = Bs X + bs
        rel_R.append(R_v)
        rel_t.append(bm - R_v @ bs)
    R0 = average_rotations(rel_R)
    t0 = np.median(np.array(rel_t), axis=0)
    spread_deg = float(np.median([rotation_angle_deg(Rv @ R0.T) for Rv in rel_R]))
    spread_mm = float(np.median([1000 * np.linalg.norm(tv - t0) for tv in rel_t]))

    views = list(common)
    dropped: dict[str, float] = {}
    for second in (False, True):
        fit = _joint_fit(
            o,
            [master_points[v] for v in views],
            [slave_points[v] for v in views],
            master,
            slave,
            R0,
            t0,
        )
        per_view = {
            v: (_rms(a), _rms(b)) for v, a, b in zip(views, fit.res_m, fit.res_s, strict=True)
        }
        if second:
            break
        worst = np.array([max(e) for e in per_view.values()])
        bad = worst > p.view_error_ratio * float(np.median(worst))
        if not bad.any():
            break
        dropped = {v: float(e) for v, e, b in zip(views, worst, bad, strict=True) if b}
        R0, t0 = fit.R, fit.t
        views = [v for v, b in zip(views, bad, strict=True) if not b]
        if len(views) < p.min_views:
            break
    rms_m = _rms(np.concatenate(fit.res_m))
    rms_s = _rms(np.concatenate(fit.res_s))
    focal = float(np.mean(np.diag(slave.K)[:2]))
    err_mm = np.concatenate(
        [
            np.linalg.norm(r, axis=1) * z * 1000.0 / focal
            for r, z in zip(fit.res_s, fit.depth_s, strict=True)
        ]
    )
    sd = np.sqrt(np.clip(np.diag(fit.cov6), 0, None))
    dist = [float(np.linalg.norm(b)) for _, b in fit.boards]
    res = PoseResult(
        camera=name,
        master=master.name,
        R=fit.R,
        t=fit.t,
        views=views,
        dropped=dropped,
        missing=missing,
        rms_master_px=rms_m,
        rms_slave_px=rms_s,
        rms_slave_mm=float(np.sqrt(np.mean(err_mm**2))),
        per_view_px=per_view,
        sigma_position_mm=sd[3:6] * 1000.0,
        sigma_rotation_deg=np.degrees(sd[:3]),
        single_view_spread_deg=spread_deg,
        single_view_spread_mm=spread_mm,
        distance_range_m=(min(dist), max(dist)),
    )
    _check(res, len(common), p)
    return res


def _check(res: PoseResult, n_common: int, p: PoseFitParams) -> None:
    """Refuse an implausible pose fit (see :class:`PoseFitParams`)."""
    name, master = res.camera, res.master
    if len(res.dropped) > p.max_dropped_fraction * n_common or len(res.views) < p.min_views:
        raise CalibrationError(
            "inconsistent_views",
            f"{name}: {len(res.dropped)} of {n_common} views disagree with the others "
            f"(RMS error > {p.view_error_ratio:g} x the median view's: "
            f"{', '.join(f'{v} {e:.2f} px' for v, e in res.dropped.items())}); are the images "
            f"of a view taken at the same instant, and the rig unchanged during the series?",
        )
    worst = max(res.rms_master_px, res.rms_slave_px)
    if not worst <= p.max_rms_px:
        raise CalibrationError(
            "implausible_residual",
            f"{name}: joint fit RMS error {res.rms_master_px:.2f} px ({master}) / "
            f"{res.rms_slave_px:.2f} px ({name}) > {p.max_rms_px:g} px: the views named alike "
            f"are not simultaneous, the target is numbered differently in the two cameras, "
            f"or the intrinsics in rig.toml are wrong (run 'phenofuse calibrate intrinsics' "
            f"first)",
        )
    lat = float(np.max(res.sigma_position_mm[:2]))
    ax = float(res.sigma_position_mm[2])
    rot = float(np.max(res.sigma_rotation_deg))
    if not (lat <= p.max_sigma_mm and ax <= p.max_sigma_axial_mm and rot <= p.max_sigma_deg):
        raise CalibrationError(
            "ill_conditioned",
            f"{name}: the views do not constrain the pose (standard deviation "
            f"{lat:.2f} mm lateral, {ax:.2f} mm axial, {rot:.3f} deg; bars {p.max_sigma_mm:g} "
            f"mm, {p.max_sigma_axial_mm:g} mm, {p.max_sigma_deg:g} deg): image the target at "
            f"several distances (a fronto-parallel target needs a range of distances) or "
            f"tilted, over more of the image",
        )


# ------------------------------------------------------------------------------ captures
@dataclass(frozen=True)
class MatchSet:
    """Key-point matches between master and slave in one capture.

    Attributes
    ----------
    name : str
        Capture id.
    master_px, slave_px : numpy.ndarray
        N x 2 matched positions (px, distorted images).
    distance_m : float
        Distance from the master (m) of the plane the matches are taken to lie on (the
        canopy distance of the capture: stereo, DDTM or the nominal distance).
    """

    name: str
    master_px: np.ndarray
    slave_px: np.ndarray
    distance_m: float


def _normalised(cam: PinholeCamera, px: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates (N x 2)."""
    return cv2.undistortPoints(
        np.asarray(px, np.float64).reshape(-1, 1, 2), cam.K, cam.dist
    ).reshape(-1, 2)


def _plane_residual(x, xm, xs, d, focal):
    """Slave reprojection errors (px) of matches on the planes ``z_master = d_k``."""
    R, t = _rot(x[:3]), x[3:6]
    out = []
    for a, b, dk in zip(xm, xs, d, strict=True):
        P = np.column_stack([a * dk, np.full(len(a), dk)])
        ps = (P - t) @ R
        out.append(((ps[:, :2] / ps[:, 2:3] - b) * focal).ravel())
    return np.concatenate(out)


def _relief_fit(xm, xs, d, focal, x0, inlier_px):
    """Pose and one depth per match, ``z_i = d_k exp(e_i)``, with each capture's mean ``e``
    held at 0 (a stiff extra residual per capture): the matched points lie at the capture's
    distance in the geometric mean, so the distances keep fixing the scale and the ``1/d``
    lever that separates translation from rotation, while the relief no longer biases it.

    Returns the parameters, the residual (px, inliers), the sparse Jacobian and the inlier
    masks per capture.
    """
    from scipy.sparse import csr_matrix, hstack, vstack

    a = np.concatenate(xm)
    b = np.concatenate(xs)
    cap = np.concatenate([np.full(len(m), k) for k, m in enumerate(xm)])
    dk = np.asarray(d, float)[cap]
    n, K = len(a), len(xm)
    counts = np.bincount(cap, minlength=K).astype(float)

    def match_res(x, sel):
        R, t = _rot(x[:3]), x[3:6]
        z = dk[sel] * np.exp(np.clip(x[6:][sel], -3.0, 3.0))
        P = np.column_stack([a[sel] * z[:, None], z])
        ps = (P - t) @ R
        return (ps[:, :2] / ps[:, 2:3] - b[sel]) * focal

    def gauge(x, sel):
        c = np.bincount(cap[sel], weights=x[6:][sel], minlength=K) / np.maximum(
            np.bincount(cap[sel], minlength=K), 1
        )
        return 100.0 * c

    def fun(x, sel):
        return np.concatenate([match_res(x, sel).ravel(), gauge(x, sel)])

    def jac(x, sel):
        m = int(sel.sum())
        f0 = match_res(x, sel)
        cols = []
        for j in range(6):
            dx = np.zeros_like(x)
            dx[j] = 1e-7
            cols.append(((match_res(x + dx, sel) - f0) / 1e-7).reshape(-1, 1))
        dx = np.zeros_like(x)
        dx[6:] = 1e-7
        de = (match_res(x + dx, sel) - f0) / 1e-7  # each match moves only with its own e
        idx = np.flatnonzero(sel)
        rows = np.arange(2 * m)
        J_e = csr_matrix((de.ravel(), (rows, np.repeat(idx, 2))), shape=(2 * m, n))
        top = hstack([csr_matrix(np.hstack(cols)), J_e])
        n_sel = np.maximum(np.bincount(cap[sel], minlength=K), 1)
        G = csr_matrix((100.0 / n_sel[cap[idx]], (cap[idx], idx)), shape=(K, n))
        bottom = hstack([csr_matrix((K, 6)), G])
        return vstack([top, bottom]).tocsr()

    x = np.concatenate([x0, np.zeros(n)])
    sel = np.ones(n, bool)
    for robust in (True, False):
        sol = least_squares(
            fun,
            x,
            jac=jac,
            args=(sel,),
            loss="soft_l1" if robust else "linear",
            f_scale=inlier_px,
            x_scale="jac",
        )
        x = sol.x
        if robust:
            err = np.linalg.norm(match_res(x, np.ones(n, bool)), axis=1)
            sel = err <= inlier_px
    r = match_res(x, sel)
    split = np.cumsum(counts.astype(int))[:-1]
    return x, r, jac(x, sel), np.split(sel, split)


def _pose_normal_inverse(J, n_gauge: int) -> np.ndarray:
    """``(JᵀJ)⁻¹`` restricted to the 6 pose parameters of the relief fit, by the Schur
    complement: the depth block of ``JᵀJ`` is diagonal (each depth moves only its match)
    plus the ``n_gauge`` gauge rows' low-rank part (Woodbury), so no dense inverse of the
    thousands of depth parameters is needed."""
    J = J.tocsc()
    Jp = J[:, :6].toarray()
    Je = J[:, 6:]
    Jm, G = Je[:-n_gauge], Je[-n_gauge:].toarray()
    A = Jp.T @ Jp
    B = np.asarray(Je.T @ Jp)  # n x 6
    dd = np.asarray(Jm.multiply(Jm).sum(axis=0)).ravel()
    dinv = np.where(dd > 0, 1.0 / np.where(dd > 0, dd, 1.0), 0.0)
    DB = dinv[:, None] * B
    M = np.eye(n_gauge) + (G * dinv) @ G.T
    DB -= (dinv[:, None] * G.T) @ np.linalg.solve(M, G @ DB)
    return np.linalg.pinv(A - B.T @ DB)


def fit_pose_from_matches(
    matches: Sequence[MatchSet],
    master: PinholeCamera,
    slave: PinholeCamera,
    min_captures: int = 2,
    min_matches: int = 30,
    min_inverse_distance_span: float = 0.1,
    inlier_px: float = 1.5,
    relief: bool = True,
) -> PoseResult:
    """Slave pose from matches on canopy (or ground, panel) captures at several distances.

    Stage 1 (plane): each capture's matches are taken to lie on the plane
    ``z_master = d_k``, so with undistorted normalised coordinates the slave sees
    ``x_s ~ R^T (d_k [x_m, 1] - t)`` (:func:`phenofuse.geometry.plane_homography`
    inverted): 6 unknowns shared by every capture. The rotation is what stays constant
    with distance, the translation what scales with ``1/d_k``, hence the need for a range
    of distances. Least squares with a soft-L1 loss started at the identity.

    Stage 2 (``relief``): every match gets its own depth ``z_i = d_k exp(e_i)`` with the
    mean of ``e`` over each capture held at 0: ``d_k`` is then the geometric mean distance
    of the capture's matched points rather than the distance of all of them, so relief
    leaves no parallax residual behind. The matches beyond ``inlier_px`` after a soft-L1
    pass are dropped and the fit repeated. The scale of the translation is that of the
    distances: a distance 1 % off (e.g. the median depth of a canopy whose matched points
    lie higher) scales the position by 1 %.

    Parameters
    ----------
    matches
        One :class:`MatchSet` per capture.
    master, slave
        Cameras with calibrated intrinsics.
    min_captures
        Fewest captures with at least ``min_matches`` matches.
    min_matches
        Fewest matches for a capture to count.
    min_inverse_distance_span
        Smallest ``max(1/d) - min(1/d)`` over the captures (1/m); below it the
        translation cannot be told from the rotation (0.1/m: e.g. 1.2 m and 1.4 m).
    inlier_px
        Inlier threshold on the slave reprojection error (px).
    relief
        Run stage 2.

    Returns
    -------
    PoseResult
        ``method = "captures"``; ``rms_master_px`` is 0 (the master positions are the
        fixed side), ``rms_slave_mm`` the inlier error on the canopy; ``notes`` hold the
        inlier count.

    Raises
    ------
    CalibrationError
        ``too_few_views`` (captures), ``ill_conditioned`` (distance span).
    """
    name = slave.name
    used = [m for m in matches if len(m.master_px) >= min_matches]
    missing = sorted(m.name for m in matches if len(m.master_px) < min_matches)
    if len(used) < min_captures:
        raise CalibrationError(
            "too_few_views",
            f"{name}: {len(used)} captures with >= {min_matches} matches, {min_captures} "
            f"needed (too few matches: {', '.join(missing) or 'none'})",
        )
    inv = np.array([1.0 / m.distance_m for m in used])
    if inv.max() - inv.min() < min_inverse_distance_span:
        raise CalibrationError(
            "ill_conditioned",
            f"{name}: capture distances {1 / inv.max():.2f}-{1 / inv.min():.2f} m span "
            f"{inv.max() - inv.min():.3f}/m in 1/d, {min_inverse_distance_span:g}/m needed: "
            f"with one distance the translation cannot be told from the rotation; add "
            f"captures at other heights",
        )
    xm = [_normalised(master, m.master_px) for m in used]
    xs = [_normalised(slave, m.slave_px) for m in used]
    d = [m.distance_m for m in used]
    focal = float(np.mean(np.diag(slave.K)[:2]))
    sol = least_squares(
        _plane_residual, np.zeros(6), args=(xm, xs, d, focal), loss="soft_l1", f_scale=inlier_px
    )
    notes = []
    if relief:
        x, r, J, keep = _relief_fit(xm, xs, d, focal, sol.x, inlier_px)
        n_free = 6 + int(sum(k.sum() for k in keep))  # the dropped matches' depths are idle
        normal_inv = _pose_normal_inverse(J, len(used))
    else:
        err = np.linalg.norm(_plane_residual(sol.x, xm, xs, d, focal).reshape(-1, 2), axis=1)
        split = np.cumsum([len(q) for q in xm])[:-1]
        keep = [e <= inlier_px for e in np.split(err, split)]
        xm_k = [q[k] for q, k in zip(xm, keep, strict=True)]
        xs_k = [q[k] for q, k in zip(xs, keep, strict=True)]
        sol = least_squares(_plane_residual, sol.x, args=(xm_k, xs_k, d, focal))
        x, r, J = sol.x, sol.fun.reshape(-1, 2), sol.jac
        n_free = 6
        normal_inv = np.linalg.pinv(J.T @ J)
    R, t = _rot(x[:3]), x[3:6]
    r = np.asarray(r).reshape(-1, 2)
    s2 = float(np.sum(r**2)) / max(1, r.size - n_free)
    sd = np.sqrt(np.clip(np.diag(normal_inv) * s2, 0, None))
    per_view, offs, mm = {}, 0, []
    for m, k, dk in zip(used, keep, d, strict=True):
        n = int(k.sum())
        rv = r[offs : offs + n]
        offs += n
        per_view[m.name] = (0.0, _rms(rv) if n else float("nan"))
        mm.append(np.linalg.norm(rv, axis=1) * dk * 1000.0 / focal)
    mm_all = np.concatenate(mm)
    notes.insert(
        0,
        f"{int(sum(k.sum() for k in keep))} of {sum(len(q) for q in xm)} matches within "
        f"{inlier_px:g} px",
    )
    return PoseResult(
        camera=name,
        master=master.name,
        R=R,
        t=t,
        views=[m.name for m in used],
        dropped={},
        missing=missing,
        rms_master_px=0.0,
        rms_slave_px=_rms(r),
        rms_slave_mm=float(np.sqrt(np.mean(mm_all**2))),
        per_view_px=per_view,
        sigma_position_mm=sd[3:6] * 1000.0,
        sigma_rotation_deg=np.degrees(sd[:3]),
        distance_range_m=(float(min(d)), float(max(d))),
        method="captures",
        notes=notes,
    )
