"""Pinhole camera geometry of the rig.

Conventions (used by every stage and by the simulator)
------------------------------------------------------
* Camera frame (OpenCV): x to the right of the image, y down the image, z along the optical
  axis (towards the ground for a nadir camera). Units: metres.
* Rig frame = the master camera's frame.  A camera's pose in ``rig.toml`` is its centre
  ``position_mm`` in the rig frame and ``rotation_deg`` = (a, b, c), rotations about x, y, z
  applied in that order, so that a point ``p_cam`` of the camera frame is
  ``p_rig = R @ p_cam + C`` with ``R = Rz(c) @ Ry(b) @ Rx(a)``.
* Pixel centres are at integer coordinates; (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.config import CameraConfig, RigConfig


def rotation_matrix(rotation_deg: np.ndarray | list[float]) -> np.ndarray:
    """Rotation matrix ``Rz @ Ry @ Rx`` from angles about x, y, z (degrees, applied x first).

    Parameters
    ----------
    rotation_deg
        (a, b, c) in degrees.

    Returns
    -------
    numpy.ndarray
        3 x 3 float64 rotation matrix.
    """
    a, b, c = np.radians(np.asarray(rotation_deg, dtype=float))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_to_deg(rotation: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_matrix`: angles (deg) about x, y, z applied x first."""
    r = np.asarray(rotation, dtype=float)
    b = np.arcsin(-np.clip(r[2, 0], -1.0, 1.0))
    a = np.arctan2(r[2, 1], r[2, 2])
    c = np.arctan2(r[1, 0], r[0, 0])
    return np.degrees([a, b, c])


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera placed in the rig frame.

    Attributes
    ----------
    name : str
        Sensor name.
    width, height : int
        Image size in px.
    K : numpy.ndarray
        3 x 3 intrinsic matrix (px).
    dist : numpy.ndarray
        OpenCV distortion coefficients.
    R : numpy.ndarray
        3 x 3 rotation, camera frame -> rig frame.
    C : numpy.ndarray
        Camera centre in the rig frame (m).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    C: np.ndarray

    @classmethod
    def from_config(cls, name: str, cam: CameraConfig) -> PinholeCamera:
        """Build from a ``[cameras.NAME]`` table (fx/fy derived from the FOV when absent)."""
        cx, cy = cam.principal_point
        K = np.array([[cam.focal_x, 0.0, cx], [0.0, cam.focal_y, cy], [0.0, 0.0, 1.0]])
        return cls(
            name=name,
            width=cam.width,
            height=cam.height,
            K=K,
            dist=np.asarray(cam.distortion, dtype=float),
            R=rotation_matrix(cam.rotation_deg),
            C=np.asarray(cam.position_mm, dtype=float) / 1000.0,
        )

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    def to_camera(self, points_rig: np.ndarray) -> np.ndarray:
        """Rig-frame points (N x 3, m) -> camera-frame points (N x 3, m)."""
        return (np.asarray(points_rig, dtype=float) - self.C) @ self.R

    def to_rig(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N x 3, m) -> rig-frame points (N x 3, m)."""
        return np.asarray(points_cam, dtype=float) @ self.R.T + self.C

    def project(self, points_rig: np.ndarray, distort: bool = True) -> np.ndarray:
        """Project rig-frame points (N x 3, m) to pixels (N x 2); NaN behind the camera."""
        pc = self.to_camera(points_rig)
        out = np.full((len(pc), 2), np.nan)
        front = pc[:, 2] > 1e-9
        if not np.any(front):
            return out
        if distort and self.has_distortion:
            px, _ = cv2.projectPoints(
                pc[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist
            )
            out[front] = px.reshape(-1, 2)
        else:
            xy = pc[front, :2] / pc[front, 2:3]
            out[front] = xy @ self.K[:2, :2].T + self.K[:2, 2]
        return out

    def rays(self, pixels: np.ndarray, undistort: bool = True) -> np.ndarray:
        """Unit viewing directions in the rig frame (N x 3) of pixel positions (N x 2)."""
        pix = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if undistort and self.has_distortion:
            norm = cv2.undistortPoints(pix.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
        else:
            norm = (pix - self.K[:2, 2]) / np.diag(self.K)[:2]
        d = np.column_stack([norm, np.ones(len(norm))])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ self.R.T

    def pixel_grid(self) -> np.ndarray:
        """All pixel centres as an (H*W) x 2 array of (x, y), row-major."""
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        return np.column_stack([xs.ravel(), ys.ravel()]).astype(float)


def relative_pose(slave: PinholeCamera, master: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Pose (R, t) with ``p_master = R @ p_slave + t`` (camera frames, m)."""
    R = master.R.T @ slave.R
    t = master.R.T @ (slave.C - master.C)
    return R, t


def plane_homography(slave: PinholeCamera, master: PinholeCamera, distance_m: float) -> np.ndarray:
    """Homography slave pixels -> master pixels induced by the plane ``z_master = distance_m``.

    This is the geometric DDTM: ``H(d) = K_m (R + t n_s^T / d_s) K_s^-1`` with the plane
    normal ``n_s`` and distance ``d_s`` expressed in the slave frame (lens distortion ignored:
    undistort first).

    Parameters
    ----------
    slave, master
        The two cameras.
    distance_m
        Distance of the fronto-parallel plane from the master camera along its optical axis (m).

    Returns
    -------
    numpy.ndarray
        3 x 3 homography normalised so that ``H[2, 2] == 1``.
    """
    R, t = relative_pose(slave, master)
    n_m = np.array([0.0, 0.0, 1.0])
    n_s = R.T @ n_m
    d_s = distance_m - n_m @ t
    H = master.K @ (R + np.outer(t, n_s) / d_s) @ np.linalg.inv(slave.K)
    return H / H[2, 2]


def rig_cameras(rig: RigConfig) -> dict[str, PinholeCamera]:
    """Every camera of a rig as a :class:`PinholeCamera`, keyed by sensor name."""
    return {name: PinholeCamera.from_config(name, cam) for name, cam in rig.cameras.items()}
