"""Target detection on rendered images: chessboard corners and heated-disk centroids."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from phenofuse.calibrate.targets import (
    ChessboardTarget,
    DiskTarget,
    find_chessboard_corners,
    find_disk_centroids,
    render_target,
)
from phenofuse.geometry import PinholeCamera, rotation_matrix

PX_PER_MM = 4.0


def _camera(width=1280, height=1024, hfov=38.26, dist=(-0.1, 0.05, 0, 0, 0)):
    f = width / 2 / np.tan(np.radians(hfov / 2))
    K = np.array([[f, 0, width / 2 + 0.3], [0, f, height / 2 - 0.4], [0, 0, 1]])
    return PinholeCamera("cam", width, height, K, np.asarray(dist, float), np.eye(3), np.zeros(3))


def _pose(size_m, distance, angles, offset=(0.0, 0.0)):
    R = rotation_matrix(angles)
    centre = np.array([offset[0], offset[1], distance])
    return R, centre - R @ np.array([size_m[0] / 2, size_m[1] / 2, 0.0])


def _render(cam, picture, origin, R, t, background, blur_target, blur_px, noise, seed):
    pic = cv2.GaussianBlur(picture, (0, 0), blur_target) if blur_target > 0 else picture
    img = render_target(cam, pic, origin, PX_PER_MM, R, t, background)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    rng = np.random.default_rng(seed)
    return img + rng.normal(0.0, noise, img.shape).astype(np.float32)


def _truth(cam, target, R, t):
    return cam.project(target.object_points().astype(float) @ R.T + t)


def test_chessboard_corners_sub_pixel():
    cam = _camera()
    board = ChessboardTarget(10, 7, 26.0)
    picture, origin = board.image(PX_PER_MM)
    R, t = _pose((0.26, 0.182), 0.85, [12, -18, 4], (0.04, -0.02))
    img = _render(cam, picture, origin, R, t, 0.5, 1.0, 0.7, 0.01, 0)
    img8 = np.clip(img * 255, 0, 255).astype(np.uint8)
    corners = find_chessboard_corners(img8, board)
    assert corners is not None and corners.shape == (54, 2)
    truth = _truth(cam, board, R, t)
    # the board is symmetric under a 180° turn: accept either numbering, then check it is
    # the "first point nearest the top-left" one
    err = min(np.abs(corners - truth).max(), np.abs(corners - truth[::-1]).max())
    assert err < 0.15  # measured ~0.05 px on a blurred, noisy render
    assert corners[0].sum() < corners[-1].sum()
    # uint16 input is stretched to 8 bits and found too
    img16 = np.clip(img * 4095, 0, 4095).astype(np.uint16)
    assert find_chessboard_corners(img16, board) is not None


def test_chessboard_absent_returns_none():
    rng = np.random.default_rng(1)
    img = rng.integers(100, 140, (480, 640), dtype=np.uint8)
    assert find_chessboard_corners(img, ChessboardTarget()) is None


def test_disk_target_layout():
    t = DiskTarget()
    assert t.plate_mm == (360.0, 280.0)  # thesis: 36 x 28 cm plate
    pts = t.object_points()
    assert pts.shape == (12, 3)
    assert np.allclose(np.diff(pts[:4, 0]), 0.08)  # centres 8 cm apart
    assert np.allclose(pts[0, :2], [0.06, 0.06])


@pytest.mark.parametrize("roll", [5.0, 180.0 + 5.0])
def test_disk_centroids_visible_dark_disks(roll):
    cam = _camera()
    target = DiskTarget()
    picture, origin = target.image(PX_PER_MM, disk_value=0.08, plate_value=0.9)
    R, t = _pose((0.36, 0.28), 1.2, [15, -10, roll], (0.03, 0.02))
    img = _render(cam, picture, origin, R, t, 0.3, 1.0, 0.7, 0.01, 2)
    found = find_disk_centroids(img, target, "dark")
    assert found is not None and found.shape == (12, 2)
    truth = _truth(cam, target, R, t)
    if roll > 90:  # the numbering restarts at the disk nearest the image's top-left
        truth = truth[::-1]
    err = np.linalg.norm(found - truth, axis=1)
    # centroid of a projected disk vs projected centre: perspective + distortion bias
    # ~0.1 px at 20° tilt; measured max 0.18 px
    assert err.max() < 0.3
    assert found[0].sum() < found[-1].sum()


def test_disk_centroids_thermal_blurred_warm_disks():
    cam = _camera(640, 480, 33.0, dist=(-0.2, 0.1, 0, 0, 0))
    target = DiskTarget()
    picture, origin = target.image(PX_PER_MM, disk_value=45.0, plate_value=5.0)  # °C
    # heat diffusion: the warm disks bleed into the cold plate (8 mm Gaussian)
    picture = cv2.GaussianBlur(picture, (0, 0), 8.0 * PX_PER_MM)
    R, t = _pose((0.36, 0.28), 1.0, [-10, 12, -3])
    img = _render(cam, picture, origin, R, t, 20.0, 0.0, 0.8, 0.1, 3)
    found = find_disk_centroids(img, target, "bright")
    assert found is not None
    err = np.linalg.norm(found - _truth(cam, target, R, t), axis=1)
    assert err.max() < 0.3  # symmetric blur leaves the centroid in place
    # the same image read with the wrong polarity does not give a grid
    assert find_disk_centroids(img, target, "dark") is None


def test_disk_centroids_missing_disk_returns_none():
    cam = _camera()
    target = DiskTarget()
    picture, origin = target.image(PX_PER_MM)
    picture[: int(80 * PX_PER_MM), : int(80 * PX_PER_MM)] = 0.95  # first disk removed
    R, t = _pose((0.36, 0.28), 1.2, [0, 0, 0])
    img = _render(cam, picture, origin, R, t, 0.3, 1.0, 0.7, 0.01, 4)
    assert find_disk_centroids(img, target, "dark") is None
