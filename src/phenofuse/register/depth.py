"""Depth-aware, parallax-exact registration (the project's own method).

Given the depth of every master pixel (z along the master optical axis, m, e.g. from the
stereo pair), each master pixel ray is scaled to its 3-D point, moved into the slave camera
through the calibrated rig poses and projected: a per-pixel master -> slave mapping, applied
once with :func:`cv2.remap` (bilinear).  Unlike any global homography, this is exact for every
canopy height.

Occlusion: a master point that a slave cannot see (hidden behind a nearer surface from the
slave's viewpoint) is found by forward-projecting the master depth into the slave and
z-buffering; such pixels are flagged (NaN in the aligned image), never filled with the
occluder's values.  Pixels without depth take the global/local stand-in transform.
"""

from __future__ import annotations

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera
from phenofuse.params.registration import DepthParams, EccParams
from phenofuse.register.methods import MethodOutput, ecc_warp
from phenofuse.register.transform import RegistrationError, Transform, grey, warp_image
from phenofuse.stereo.disparity import fill_gaps

_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def normalised_rays(camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (x/z, y/z) of every pixel, float32 H x W each.

    Cached per intrinsics (the undistortion of a full frame costs ~0.1 s).
    """
    key = (camera.width, camera.height, camera.K.tobytes(), camera.dist.tobytes())
    if key not in _RAY_CACHE:
        if len(_RAY_CACHE) > 16:
            _RAY_CACHE.clear()
        if camera.has_distortion:
            pix = camera.pixel_grid().astype(np.float32).reshape(-1, 1, 2)
            n = cv2.undistortPoints(pix, camera.K, camera.dist).reshape(
                camera.height, camera.width, 2
            )
            nx, ny = n[..., 0], n[..., 1]
        else:
            xs = (np.arange(camera.width) - camera.K[0, 2]) / camera.K[0, 0]
            ys = (np.arange(camera.height) - camera.K[1, 2]) / camera.K[1, 1]
            nx, ny = np.meshgrid(xs, ys)
        _RAY_CACHE[key] = (nx.astype(np.float32), ny.astype(np.float32))
    return _RAY_CACHE[key]


def master_to_slave(
    depth: np.ndarray, master: PinholeCamera, slave: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slave pixel of every master pixel of known depth.

    Parameters
    ----------
    depth
        H x W float depth (z in the master camera frame, m); NaN = unknown.
    master, slave
        Calibrated cameras (rig frame).

    Returns
    -------
    map_x, map_y : numpy.ndarray
        float32 H x W slave pixel coordinates (NaN where depth is unknown or the point is
        behind the slave).
    z_slave : numpy.ndarray
        float32 H x W depth of each point in the slave frame (m).
    """
    z = np.asarray(depth, dtype=np.float32)
    if z.shape != (master.height, master.width):
        raise ValueError(f"depth shape {z.shape} != master image {(master.height, master.width)}")
    nx, ny = normalised_rays(master)
    A = (slave.R.T @ master.R).astype(np.float32)
    b = (slave.R.T @ (master.C - slave.C)).astype(np.float32)
    X = z * (A[0, 0] * nx + A[0, 1] * ny + A[0, 2]) + b[0]
    Y = z * (A[1, 0] * nx + A[1, 1] * ny + A[1, 2]) + b[1]
    Z = z * (A[2, 0] * nx + A[2, 1] * ny + A[2, 2]) + b[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        behind = ~(Z > 1e-6)
        if slave.has_distortion:
            pts = np.stack([X, Y, Z], axis=-1).reshape(-1, 1, 3).astype(np.float64)
            good = np.isfinite(pts[:, 0, 2]) & (pts[:, 0, 2] > 1e-6)
            uv = np.full((pts.shape[0], 2), np.nan)
            if np.any(good):
                proj, _ = cv2.projectPoints(
                    pts[good], np.zeros(3), np.zeros(3), slave.K, slave.dist
                )
                uv[good] = proj.reshape(-1, 2)
            mx = uv[:, 0].reshape(z.shape).astype(np.float32)
            my = uv[:, 1].reshape(z.shape).astype(np.float32)
        else:
            K = slave.K
            mx = (K[0, 0] * X / Z + K[0, 2]).astype(np.float32)
            my = (K[1, 1] * Y / Z + K[1, 2]).astype(np.float32)
    mx[behind] = np.nan
    my[behind] = np.nan
    return mx, my, Z.astype(np.float32)


def occlusion_mask(
    map_x: np.ndarray,
    map_y: np.ndarray,
    z_slave: np.ndarray,
    slave: PinholeCamera,
    master_focal_px: float,
    tolerance_m: float = 0.02,
    tolerance_rel: float = 0.01,
) -> np.ndarray:
    """Master pixels hidden from a slave (z-test against the forward-projected master depth).

    Every master point is splatted into a z-buffer of the slave image (its 2 x 2 neighbour
    cells, at a resolution no finer than the master's); a point is occluded when it lies
    farther than ``tolerance_m + tolerance_rel * z`` behind the nearest point of its cell.

    Returns
    -------
    numpy.ndarray
        Boolean H x W mask (master frame), True = occluded in this slave.
    """
    k = max(1.0, float(slave.K[0, 0]) / float(master_focal_px))
    ws = int(np.ceil(slave.width / k)) + 2
    hs = int(np.ceil(slave.height / k)) + 2
    u = map_x / k
    v = map_y / k
    ok = np.isfinite(u) & np.isfinite(v) & np.isfinite(z_slave)
    ok &= (u > -1) & (v > -1) & (u < ws - 2) & (v < hs - 2)
    uu, vv, zz = u[ok], v[ok], z_slave[ok]
    u0 = np.floor(uu).astype(np.int64) + 1
    v0 = np.floor(vv).astype(np.int64) + 1
    zbuf = np.full(hs * ws, np.inf, dtype=np.float32)
    for dv in (0, 1):
        for du in (0, 1):
            np.minimum.at(zbuf, (v0 + dv) * ws + (u0 + du), zz)
    near = zbuf[(np.rint(vv).astype(np.int64) + 1) * ws + np.rint(uu).astype(np.int64) + 1]
    occ = np.zeros(map_x.shape, dtype=bool)
    occ[ok] = zz > near + tolerance_m + tolerance_rel * zz
    return occ


def fill_depth_holes(
    depth: np.ndarray, window_px: int = 5, min_valid: float = 0.5, iterations: int = 3
) -> np.ndarray:
    """Conservative hole filling of a depth map.

    A missing pixel is filled only when at least ``min_valid`` of its ``window_px`` x
    ``window_px`` neighbours have a depth, with the **farthest** of them (holes in a depth map
    projected from another viewpoint are mostly disocclusions of the background); repeated
    ``iterations`` times, so only holes up to about ``iterations * window_px / 2`` px wide are
    closed and large gaps stay NaN. This is the stereo stage's gap filling (Yun's method,
    :func:`phenofuse.stereo.disparity.fill_gaps`) with the largest depth for the smallest
    disparity, and ``min_valid`` counted over the neighbours rather than the whole window.

    Returns
    -------
    numpy.ndarray
        float32 depth map, NaN where still unknown.
    """
    need = min_valid * (window_px * window_px - 1)
    return fill_gaps(depth, window_px, need, iterations, "max")


def depth_from_points(
    points_rig: np.ndarray, master: PinholeCamera, params: DepthParams | None = None
) -> np.ndarray:
    """Depth map of the master camera from a point cloud (e.g. the stereo left camera's).

    Points are projected into the master camera (lens distortion included), z-buffered
    (nearest point wins per pixel) and holes are filled conservatively
    (:func:`fill_depth_holes`).

    Parameters
    ----------
    points_rig
        N x 3 points in the rig frame (m); non-finite rows are ignored.
    master
        Master camera.
    params
        Depth parameters (hole filling).

    Returns
    -------
    numpy.ndarray
        float32 H x W depth (z in the master frame, m), NaN = unknown.
    """
    p = params or DepthParams()
    pts = np.asarray(points_rig, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    z = master.to_camera(pts)[:, 2]
    uv = master.project(pts)
    u = np.rint(uv[:, 0])
    v = np.rint(uv[:, 1])
    ok = np.isfinite(u) & np.isfinite(v) & (z > 0)
    ok &= (u >= 0) & (v >= 0) & (u < master.width) & (v < master.height)
    idx = v[ok].astype(np.int64) * master.width + u[ok].astype(np.int64)
    buf = np.full(master.width * master.height, np.inf, dtype=np.float32)
    np.minimum.at(buf, idx, z[ok].astype(np.float32))
    buf[~np.isfinite(buf)] = np.nan
    return fill_depth_holes(
        buf.reshape(master.height, master.width),
        p.hole_fill_window_px,
        p.hole_fill_min_valid,
        p.hole_fill_iterations,
    )


def reproject_depth(
    depth: np.ndarray, source: PinholeCamera, target: PinholeCamera, params: DepthParams
) -> np.ndarray:
    """A depth map of one camera carried into another camera's grid (z-buffered).

    Parameters
    ----------
    depth
        H x W depth along ``source``'s optical axis (m); NaN where unknown.
    source, target
        The cameras (rig frame).
    params
        Hole filling and z-buffer options of :func:`depth_from_points`.

    Returns
    -------
    np.ndarray
        Depth along ``target``'s axis in its grid (m).
    """
    ok = np.isfinite(depth)
    rays = source.rays(source.pixel_grid()[ok.ravel()])  # unit rays in the rig frame
    axis = source.R[:, 2]  # the source camera's optical axis in the rig frame
    z = depth[ok].astype(float)
    points = source.C + rays * (z / (rays @ axis))[:, None]
    return depth_from_points(points, target, params)


def register_depth(
    slave: np.ndarray,
    master_camera: PinholeCamera,
    slave_camera: PinholeCamera,
    depth: np.ndarray,
    params: DepthParams | None = None,
    stand_in: Transform | None = None,
    master: np.ndarray | None = None,
    ecc: EccParams | None = None,
) -> MethodOutput:
    """Per-pixel registration of one slave from the master depth map.

    Parameters
    ----------
    slave
        Slave image, H_s x W_s (x C) (only used by the optional refinement).
    master_camera, slave_camera
        Calibrated cameras.
    depth
        Master-frame depth map (m), H x W; NaN = unknown.
    params
        Depth parameters (occlusion tolerance, hole filling, refinement).
    stand_in
        Transform used where there is no depth (best global/local method); without it those
        pixels stay without value.
    master
        Master image, needed only when ``params.refine`` is not ``"none"``.
    ecc
        ECC settings of the optional refinement.

    Returns
    -------
    MethodOutput
        Dense transform, ``occluded`` mask, metrics ``depth_fraction`` (share of master
        pixels with depth), ``occluded_fraction``, ``refine_shift_px``.

    Raises
    ------
    RegistrationError
        Less than ``params.min_valid_fraction`` of the master has depth.
    """
    p = params or DepthParams()
    z = fill_depth_holes(
        depth, p.hole_fill_window_px, p.hole_fill_min_valid, p.hole_fill_iterations
    )
    has = np.isfinite(z) & (z > 0)
    frac = float(has.mean())
    if frac < p.min_valid_fraction:
        raise RegistrationError(f"depth: only {100 * frac:.1f} % of the master has depth")
    mx, my, zs = master_to_slave(np.where(has, z, np.nan), master_camera, slave_camera)
    occ = occlusion_mask(
        mx,
        my,
        zs,
        slave_camera,
        float(master_camera.K[0, 0]),
        p.occlusion_tolerance_m,
        p.occlusion_tolerance_rel,
    )
    if stand_in is not None and not np.all(has):
        sx, sy = stand_in.maps()
        mx = np.where(has, mx, sx)
        my = np.where(has, my, sy)
    H = None if stand_in is None else stand_in.H
    metrics = {
        "depth_fraction": frac,
        "occluded_fraction": float(occ.mean()),
        "refine_shift_px": 0.0,
    }
    if p.refine != "none":
        if master is None:
            raise ValueError("a depth refinement needs the master image")
        aligned = warp_image(grey(slave), Transform.from_maps(mx, my))
        aligned[occ] = np.nan
        valid = np.isfinite(aligned)
        motion = "translation" if p.refine == "ecc_translation" else "affine"
        W, cc = ecc_warp(
            master, np.nan_to_num(aligned), valid, ecc or EccParams(pyramid_levels=1), motion
        )
        h, w = z.shape
        corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
        shift = float(np.max(np.linalg.norm((corners @ W.T)[:, :2] - corners[:, :2], axis=1)))
        metrics["refine_shift_px"] = shift
        metrics["refine_correlation"] = cc
        if shift <= p.refine_max_shift_px:
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            A = W[:2].astype(np.float64)
            nan4 = (np.nan,) * 4
            mx = cv2.warpAffine(
                mx, A, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=nan4
            )
            my = cv2.warpAffine(
                my, A, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=nan4
            )
            occ = (
                cv2.warpAffine(
                    occ.astype(np.uint8), A, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
                )
                > 0
            )
        else:
            metrics["refine_rejected"] = 1.0
    return MethodOutput(Transform.from_maps(mx, my, H), metrics, occluded=occ)
