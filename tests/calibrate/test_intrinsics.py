"""Calibration recovers known cameras from rendered target images
(docs/methods/calibration.md#accuracy-bars)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from phenofuse.calibrate.intrinsics import (
    CalibrationError,
    calibrate_intrinsics,
    calibrate_stereo,
    camera_fields,
    refine_corners,
    right_pose_in_rig,
)
from phenofuse.calibrate.targets import (
    ChessboardTarget,
    DiskTarget,
    find_chessboard_corners,
    render_target,
)
from phenofuse.config import CameraConfig
from phenofuse.geometry import PinholeCamera, relative_pose, rotation_matrix

PX_PER_MM = 4.0

# Board poses: (distance m, angles about x, y, z in deg, centre offset x, y in m).
POSES = [
    (0.75, (0, 0, 0), (0.0, 0.0)),
    (0.80, (25, 0, 3), (0.08, 0.05)),
    (0.80, (-25, 5, -4), (-0.08, -0.05)),
    (0.85, (5, 28, 2), (0.10, -0.06)),
    (0.85, (-4, -28, 6), (-0.10, 0.06)),
    (0.70, (18, 18, 10), (0.0, 0.07)),
    (0.90, (-18, 20, -8), (0.12, 0.0)),
    (0.75, (15, -20, 30), (-0.12, 0.0)),
    (0.95, (-20, -15, -25), (0.0, -0.08)),
    (0.70, (10, 10, 90), (0.05, 0.05)),
]


def _pose(size_m, distance, angles, offset):
    R = rotation_matrix(angles)
    centre = np.array([offset[0], offset[1], distance])
    return R, centre - R @ np.array([size_m[0] / 2, size_m[1] / 2, 0.0])


def _shoot(cam, picture, origin, R, t, seed, background=0.5, blur=0.7, noise=0.01, rays=None):
    img = render_target(cam, picture, origin, PX_PER_MM, R, t, background, rays)
    img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape).astype(np.float32)
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def _camera(name, width, height, f, dist, R=None, C=None):
    K = np.array([[f, 0, width / 2 + 4.2], [0, f * 1.001, height / 2 - 3.1], [0, 0, 1]])
    return PinholeCamera(
        name,
        width,
        height,
        K,
        np.asarray(dist, float),
        np.eye(3) if R is None else R,
        np.zeros(3) if C is None else np.asarray(C, float),
    )


@pytest.mark.slow
def test_chessboard_intrinsics_recovered_and_bad_image_rejected():
    cam = _camera("ms800", 1280, 1024, 1818.0, (-0.12, 0.08, 0.0005, -0.0003, 0))
    board = ChessboardTarget(10, 7, 24.0)
    picture, origin = board.image(PX_PER_MM)
    picture = cv2.GaussianBlur(picture, (0, 0), 1.0)
    rays = cam.rays(cam.pixel_grid())
    size = (board.squares_x * 0.024, board.squares_y * 0.024)
    images, names = [], []
    for i, (d, ang, off) in enumerate(POSES):
        R, t = _pose(size, d, ang, off)
        images.append(_shoot(cam, picture, origin, R, t, i, rays=rays))
        names.append(f"view_{i:02d}.tif")
    images.append(np.full((1024, 1280), 90, np.uint8))  # lens cap: no board
    names.append("blank.tif")
    # first, a view whose board is half hidden: parts of the board are found in it, which
    # must not be taken for a wrong --rows / --cols (the options are right)
    cut = images[0].copy()
    cut[:, 640:] = 128
    images.insert(0, cut)
    names.insert(0, "cut.tif")
    res = calibrate_intrinsics(images, names, board)
    print(res.K, res.dist, res.rms_px, res.per_image_error_px)
    assert res.rejected == ["cut.tif", "blank.tif"]
    assert len(res.used) == len(POSES)
    assert res.K[0, 0] == pytest.approx(cam.K[0, 0], rel=0.005)  # bar: focal within 0.5 %
    assert res.K[1, 1] == pytest.approx(cam.K[1, 1], rel=0.005)
    assert res.K[0, 2] == pytest.approx(cam.K[0, 2], abs=3.0)
    assert res.K[1, 2] == pytest.approx(cam.K[1, 2], abs=3.0)
    assert res.dist[0] == pytest.approx(cam.dist[0], abs=0.02)
    # thesis: 0.11-0.12 px on real boards; rendered corners are found to ~0.05 px
    assert res.mean_error_px < 0.15
    assert set(res.per_image_error_px) == set(res.used)
    fields = res.camera_fields()
    CameraConfig(kind="mono", bit_depth=10, band_nm=800, **fields)  # valid rig.toml keys


def test_disk_target_intrinsics_of_thermal_camera():
    f = 320 / np.tan(np.radians(33.0 / 2))  # 640 px, HFOV 33°
    cam = _camera("thermal", 640, 480, f, (-0.15, 0.1, 0, 0, 0))
    target = DiskTarget()
    picture, origin = target.image(PX_PER_MM, disk_value=40.0, plate_value=0.0)
    picture = cv2.GaussianBlur(picture, (0, 0), 5.0 * PX_PER_MM)  # heat diffusion (5 mm)
    size = tuple(v / 1000 for v in target.plate_mm)
    rays = cam.rays(cam.pixel_grid())
    images = []
    for i, (d, ang, off) in enumerate(POSES):
        R, t = _pose(size, d + 0.35, ang, off)
        img = render_target(cam, picture, origin, PX_PER_MM, R, t, 15.0, rays)
        rng = np.random.default_rng(10 + i)
        images.append(img + rng.normal(0, 0.05, img.shape).astype(np.float32))
    res = calibrate_intrinsics(
        images, [f"t{i}" for i in range(len(images))], target, polarity="bright", tangential=False
    )
    print(res.K, res.dist, res.rms_px, res.rejected)
    assert not res.rejected
    # 12 points per view give a weaker calibration than a chessboard: 1 % on the focal
    assert res.K[0, 0] == pytest.approx(cam.K[0, 0], rel=0.01)
    assert res.mean_error_px < 0.3  # thesis thermal calibration: 0.24 px


@pytest.mark.slow
def test_stereo_calibration_recovers_focal_and_baseline():
    f = 1280 / 2 / np.tan(np.radians(44.3 / 2))  # thesis pair after 2 x 2 binning
    left = _camera("rgb_left", 1280, 1024, f, (-0.05, 0.02, 0, 0, 0), C=(-0.025, 0, 0))
    right = _camera(
        "rgb_right",
        1280,
        1024,
        f * 1.003,
        (-0.045, 0.015, 0, 0, 0),
        R=rotation_matrix([0.3, -0.5, 0.2]),
        C=(0.0252, 0.0004, -0.0003),
    )
    board = ChessboardTarget(10, 7, 26.0)
    picture, origin = board.image(PX_PER_MM)
    picture = cv2.GaussianBlur(picture, (0, 0), 1.0)
    size = (board.squares_x * 0.026, board.squares_y * 0.026)
    rl, rr = left.rays(left.pixel_grid()), right.rays(right.pixel_grid())
    L, Rimg, names = [], [], []
    for i, (d, ang, off) in enumerate(POSES):
        Rb, t = _pose(size, d + 0.1, ang, off)
        L.append(_shoot(left, picture, origin, Rb, t, 2 * i, rays=rl))
        Rimg.append(_shoot(right, picture, origin, Rb, t, 2 * i + 1, rays=rr))
        names.append(f"pair_{i:02d}")
    # a pair whose right image misses the board is rejected by name
    L.append(L[0])
    Rimg.append(np.full_like(Rimg[0], 128))
    names.append("right_covered")
    res = calibrate_stereo(L, Rimg, names, board)
    R_true, T_true = relative_pose(left, right)
    print(res.baseline_m, res.T, res.rms_px, res.mean_error_px, res.rejected)
    assert res.rejected == ["right_covered"]
    assert res.baseline_m == pytest.approx(np.linalg.norm(T_true), abs=0.001)  # bar: 1 mm
    assert res.left.K[0, 0] == pytest.approx(left.K[0, 0], rel=0.005)
    assert res.right.K[0, 0] == pytest.approx(right.K[0, 0], rel=0.005)
    angle = np.degrees(np.arccos(np.clip((np.trace(res.R @ R_true.T) - 1) / 2, -1, 1)))
    assert angle < 0.1
    assert res.mean_error_px["left"] < 0.15 and res.mean_error_px["right"] < 0.15
    assert set(res.per_image_error_px["pair_03"]) == {"left", "right"}
    # right camera pose in the rig from the left camera's pose
    fields = res.rig_fields(left_position_mm=[-25.0, 0.0, 0.0])
    assert np.allclose(fields["right"]["position_mm"], right.C * 1000, atol=1.0)
    assert np.allclose(fields["right"]["rotation_deg"], [0.3, -0.5, 0.2], atol=0.1)
    CameraConfig(kind="rgb", bit_depth=12, **fields["right"])


def test_right_pose_in_rig_inverts_relative_pose():
    left_R, left_C = rotation_matrix([1.0, -2.0, 0.5]), np.array([0.1, -0.05, 0.01])
    right = PinholeCamera(
        "r",
        10,
        10,
        np.eye(3),
        np.zeros(5),
        rotation_matrix([0.4, 3.0, -1.0]),
        np.array([0.15, -0.05, 0.0]),
    )
    left = PinholeCamera("l", 10, 10, np.eye(3), np.zeros(5), left_R, left_C)
    R, T = relative_pose(left, right)  # p_right = R p_left + T
    rR, rC = right_pose_in_rig(left_R, left_C, R, T)
    np.testing.assert_allclose(rR, right.R, atol=1e-12)
    np.testing.assert_allclose(rC, right.C, atol=1e-12)


def test_too_few_images_raise_typed_error():
    board = ChessboardTarget()
    blank = [np.zeros((240, 320), np.uint8)] * 3
    with pytest.raises(CalibrationError) as exc:
        calibrate_intrinsics(blank, ["a", "b", "c"], board)
    assert exc.value.reason == "too_few_images"
    with pytest.raises(CalibrationError) as exc:
        calibrate_intrinsics(blank, ["a", "b"], board)
    assert exc.value.reason == "count_mismatch"
    assert camera_fields(np.eye(3), np.zeros(4), (320, 240))["distortion"] == [0.0] * 5


def test_refined_corners_are_closer_to_the_truth():
    """Small (320 x 256), strongly tilted boards with area-sampled pixels (rendered 4 x 4
    finer, then averaged): corners refined by :func:`refine_corners` lie closer to the
    true projections than ``findChessboardCornersSB``'s (measured RMS 0.05 vs 0.11 px) and
    the focal comes out within 0.2 % (measured -0.09 %)."""
    big = _camera("ms", 1280, 1024, 4 * 455.0, (0, 0, 0, 0, 0))
    board = ChessboardTarget(10, 7, 24.0)
    picture, origin = board.image(8.0)
    rays = big.rays(big.pixel_grid())
    size = (board.squares_x * 0.024, board.squares_y * 0.024)
    poses = [
        (0.45, (30, 35, 10), (0.03, 0.02)),
        (0.50, (-35, 25, -8), (-0.04, 0.03)),
        (0.55, (25, -38, 5), (0.05, -0.03)),
        (0.45, (-28, -30, 12), (-0.03, -0.02)),
        (0.60, (38, 22, -12), (0.06, 0.04)),
        (0.60, (-22, 36, 3), (-0.06, -0.04)),
        (0.50, (33, -26, -4), (0.0, 0.04)),
        (0.55, (-36, -24, 9), (0.04, 0.0)),
    ]
    obj = board.object_points()
    sb, refined, dev = [], [], {"sb": [], "refined": []}
    for i, (d, ang, off) in enumerate(poses):
        R, t = _pose(size, d, ang, off)
        img = render_target(big, picture, origin, 8.0, R, t, 0.5, rays)
        img = cv2.resize(img, (320, 256), interpolation=cv2.INTER_AREA)
        img = img + np.random.default_rng(i).normal(0, 0.01, img.shape).astype(np.float32)
        grey = np.clip(img * 255, 0, 255).astype(np.uint8)
        c = find_chessboard_corners(grey, board)
        assert c is not None
        r = refine_corners(grey, c, board.pattern_size)
        true = (big.project(obj.astype(float) @ R.T + t, distort=False) + 0.5) / 4 - 0.5
        if np.linalg.norm(c[0] - true[0]) > np.linalg.norm(c[0] - true[-1]):
            true = true[::-1]
        sb.append(c)
        refined.append(r)
        dev["sb"].append(np.linalg.norm(c - true, axis=1))
        dev["refined"].append(np.linalg.norm(r - true, axis=1))
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in dev.items()}
    _, K, _, _, _ = cv2.calibrateCamera(
        [obj.reshape(-1, 1, 3)] * len(poses),
        [p.reshape(-1, 1, 2) for p in refined],
        (320, 256),
        None,
        None,
        flags=cv2.CALIB_FIX_K3,
    )
    print(rms, K[0, 0] / 455.0 - 1)
    assert rms["refined"] < 0.8 * rms["sb"]
    assert K[0, 0] == pytest.approx(455.0, rel=0.002)  # 4 x 4 pixels averaged: f / 4


def test_second_pass_drops_an_inconsistent_view():
    """A frame shot through another lens (k1 = -0.4, its corners off a homography by up to
    a few px) among good views: dropped by the robust pass, named with its error, and the
    focal stays within 0.5 % (measured +0.17 %; -2.1 % with the frame kept)."""
    cam = _camera("ms800", 640, 512, 909.0, (0, 0, 0, 0, 0))
    other = _camera("ms800", 640, 512, 909.0, (-0.4, 0.0, 0, 0, 0))
    board = ChessboardTarget(10, 7, 24.0)
    picture, origin = board.image(PX_PER_MM)
    picture = cv2.GaussianBlur(picture, (0, 0), 1.0)
    size = (board.squares_x * 0.024, board.squares_y * 0.024)
    images, names = [], []
    for i, (d, ang, off) in enumerate(POSES):
        R, t = _pose(size, d, ang, off)
        images.append(_shoot(cam, picture, origin, R, t, i))
        names.append(f"view_{i:02d}")
    R, t = _pose(size, 0.8, (20, -25, 5), (0.06, 0.05))
    images.append(_shoot(other, picture, origin, R, t, 99))
    names.append("other_lens")
    res = calibrate_intrinsics(images, names, board)
    print(res.dropped, res.K[0, 0])
    assert list(res.dropped) == ["other_lens"] and "other_lens" not in res.used
    assert res.K[0, 0] == pytest.approx(909.0, rel=0.005)
    one = calibrate_intrinsics(images, names, board, max_view_error_ratio=None)
    assert not one.dropped and "other_lens" in one.used


def test_fronto_parallel_views_refused():
    """A plate facing the camera at several distances and positions: the focal length and
    the distance trade off, and the calibration is refused with the views' tilts and the
    fix."""
    f = 160 / np.tan(np.radians(33.0 / 2))
    cam = _camera("thermal", 320, 240, f, (0, 0, 0, 0, 0))
    target = DiskTarget()
    picture, origin = target.image(PX_PER_MM, disk_value=40.0, plate_value=0.0)
    size = tuple(v / 1000 for v in target.plate_mm)
    rays = cam.rays(cam.pixel_grid())
    images = []
    for i, d in enumerate(np.linspace(1.0, 2.2, 7)):
        R, t = _pose(size, d, (0, 0, 2 * i), (0.02 * (i % 3 - 1), 0.015 * (i % 2)))
        img = render_target(cam, picture, origin, PX_PER_MM, R, t, 15.0, rays)
        rng = np.random.default_rng(i)
        images.append(img + rng.normal(0, 0.05, img.shape).astype(np.float32))
    names = [f"d{i}" for i in range(len(images))]
    with pytest.raises(CalibrationError) as exc:
        calibrate_intrinsics(images, names, target, polarity="bright", camera="thermal")
    msg = str(exc.value)
    assert exc.value.reason == "focal_unconstrained"
    assert "thermal: fx" in msg and "facing the camera" in msg and "20-40°" in msg
    # without the check the same views give a number (the silent failure): here
    # fx 2317 for 540 with a 0.06-px error and OpenCV's standard deviation of 0.05 %, a
    # huge k2 mimicking the perspective; only the views' tilts (all < 5°) tell
    res = calibrate_intrinsics(images, names, target, polarity="bright", max_focal_sd=None)
    assert abs(res.K[0, 0] / f - 1) > 0.2 and res.rms_px < 0.1
    assert max(res.tilts_deg.values()) < 10


@pytest.mark.parametrize("p12", [(0.0, 0.0), (0.004, -0.003)], ids=["none", "decentred"])
def test_tangential_terms_only_where_the_lens_has_them(p12):
    """p1 p2 trade against the principal point: fitted on a lens without decentring they
    move it by pixels at the same residual. The BIC rule (tangential_by_bic) keeps them
    for a decentred lens and fixes them at 0 otherwise; corners projected with OpenCV's
    model, 0.05 px noise, 18 tilted views of a 9 x 6 board at 320 x 256 px."""
    from phenofuse.calibrate.intrinsics import tangential_by_bic

    K = np.array([[461.0, 0, 161.2], [0, 461.5, 126.9], [0, 0, 1]])
    dist = np.array([0.02, -0.15, *p12, 0.0])
    obj = ChessboardTarget(10, 7, 24.0).object_points().astype(np.float32)
    rng = np.random.default_rng(7)
    objs, imgs = [], []
    for i in range(18):
        ang = (rng.uniform(20, 40) * (-1) ** i, rng.uniform(20, 40) * (-1) ** (i // 2), 5.0)
        R, t = _pose((0.24, 0.168), rng.uniform(0.55, 0.9), ang, rng.uniform(-0.1, 0.1, 2))
        px = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, dist)[0].reshape(-1, 2)
        imgs.append((px + rng.normal(0, 0.05, px.shape)).astype(np.float32).reshape(-1, 1, 2))
        objs.append(obj.reshape(-1, 1, 3))
    n = sum(len(i) for i in imgs)
    fits = {
        t: cv2.calibrateCamera(
            objs,
            imgs,
            (320, 256),
            None,
            None,
            flags=cv2.CALIB_FIX_K3 | (0 if t else cv2.CALIB_ZERO_TANGENT_DIST),
        )  # fmt: skip
        for t in (False, True)
    }
    keep, note = tangential_by_bic(fits[False][0] ** 2 * n, fits[True][0] ** 2 * n, n)
    assert keep == (p12 != (0.0, 0.0)), note
    err = {t: np.abs(f[1][:2, 2] - K[:2, 2]).max() for t, f in fits.items()}
    print(note, err)  # measured: none 1.05 px (1.88 with p1 p2), decentred 1.80 (3.51 without)
    assert err[keep] < min(2.0, err[not keep])
