"""Rig geometry: projection, rays and the plane homography agree."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.config import CameraConfig
from phenofuse.geometry import (
    PinholeCamera,
    plane_homography,
    relative_pose,
    rotation_matrix,
    rotation_to_deg,
)


def _cam(name, pos, rot=(0, 0, 0), dist=None):
    cfg = CameraConfig(
        kind="mono",
        width=1280,
        height=1024,
        bit_depth=10,
        fx=1818,
        fy=1818,
        band_nm=800,
        position_mm=list(pos),
        rotation_deg=list(rot),
        distortion=dist or [0.0] * 5,
    )
    return PinholeCamera.from_config(name, cfg)


def test_rotation_round_trip():
    angles = np.array([3.0, -5.0, 10.0])
    np.testing.assert_allclose(rotation_to_deg(rotation_matrix(angles)), angles, atol=1e-9)
    # x first: a 90° turn about x maps the camera's y axis onto z
    np.testing.assert_allclose(rotation_matrix([90, 0, 0]) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_project_and_rays_are_inverse():
    cam = _cam("s", (40, -30, 5), (1.0, -2.0, 3.0), dist=[-0.1, 0.02, 0.001, -0.001, 0.0])
    rng = np.random.default_rng(0)
    pts = np.column_stack(
        [rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(1.2, 1.8, 50)]
    )
    px = cam.project(pts)
    rays = cam.rays(px)
    # the ray through each projected pixel passes through its point (distance < 1 µm)
    v = pts - cam.C
    perp = v - (v * rays).sum(1, keepdims=True) * rays
    assert np.abs(perp).max() < 1e-6


def test_plane_homography_matches_projection():
    master = _cam("m", (0, 0, 0))
    slave = _cam("s", (45, 20, -3), (0.5, -0.8, 1.2))
    rng = np.random.default_rng(1)
    d = 1.6
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 30), rng.uniform(-0.2, 0.2, 30), np.full(30, d)])
    ps, pm = slave.project(pts), master.project(pts)
    H = plane_homography(slave, master, d)
    q = np.column_stack([ps, np.ones(30)]) @ H.T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], pm, atol=1e-6)
    R, t = relative_pose(slave, master)
    assert t == pytest.approx([0.045, 0.020, -0.003])
    assert np.allclose(R @ R.T, np.eye(3))
