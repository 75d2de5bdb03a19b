"""Stereo rectification (Bouguet, ``cv2.stereoRectify``) and the way back to the left grid.

The pair is given as two :class:`phenofuse.geometry.PinholeCamera` placed in the rig frame;
their relative pose gives OpenCV's ``(R, T)`` with ``p_right = R @ p_left + T``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera, relative_pose
from phenofuse.stereo.errors import StereoInputError


@dataclass(eq=False)
class Rectification:
    """Rectifying transforms of a stereo pair (Bouguet).

    Attributes
    ----------
    width, height : int
        Size of the original (and rectified) images, px.
    R1, R2 : numpy.ndarray
        3 x 3 rotations, original left / right camera frame -> rectified frame.
    P1, P2 : numpy.ndarray
        3 x 4 projection matrices of the rectified cameras (px).
    Q : numpy.ndarray
        4 x 4 disparity-to-depth matrix of ``cv2.stereoRectify``.
    roi_left, roi_right : tuple of int
        Valid rectangles (x, y, w, h) of the rectified images.
    baseline_m : float
        Distance between the two camera centres (m).
    focal_px : float
        Focal length of the rectified cameras (px).
    """

    width: int
    height: int
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    roi_left: tuple[int, int, int, int]
    roi_right: tuple[int, int, int, int]
    baseline_m: float
    focal_px: float
    _maps: dict = field(default_factory=dict, repr=False)
    _left: PinholeCamera | None = field(default=None, repr=False)
    _right: PinholeCamera | None = field(default=None, repr=False)

    @property
    def principal_point(self) -> tuple[float, float]:
        """Principal point (cx, cy) of the rectified left camera (px)."""
        return float(self.P1[0, 2]), float(self.P1[1, 2])

    def _remap_tables(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        if side not in self._maps:
            cam = self._left if side == "left" else self._right
            R = self.R1 if side == "left" else self.R2
            P = self.P1 if side == "left" else self.P2
            self._maps[side] = cv2.initUndistortRectifyMap(
                cam.K, cam.dist, R, P, (self.width, self.height), cv2.CV_16SC2
            )
        return self._maps[side]

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rectify an image pair (bilinear resampling).

        Parameters
        ----------
        left, right
            Images ``H x W`` or ``H x W x C`` of the original cameras (any dtype OpenCV remaps).

        Returns
        -------
        tuple of numpy.ndarray
            Rectified left and right images, same shape and dtype; pixels with no source are 0.
        """
        out = []
        for side, img in (("left", left), ("right", right)):
            m1, m2 = self._remap_tables(side)
            out.append(cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
        return out[0], out[1]

    def valid_mask(self) -> np.ndarray:
        """Boolean ``H x W`` mask of rectified left pixels that come from inside the
        original left image (bilinear sources all inside; cached).

        With ``alpha = 1`` the rectified image keeps every original pixel and has black
        borders (where the rectified view looks beyond the sensor); those are left out.
        """
        if "valid" not in self._maps:
            m1, m2 = self._remap_tables("left")
            ones = np.full((self.height, self.width), 255, np.uint8)
            cover = cv2.remap(ones, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            self._maps["valid"] = cover == 255
        return self._maps["valid"]

    def left_rectified_coords(self) -> np.ndarray:
        """Rectified position of every original left pixel.

        Returns
        -------
        numpy.ndarray
            float32 ``H x W x 2`` array of (x, y) in rectified left pixels (full resolution),
            computed once and cached.
        """
        if "inverse" not in self._maps:
            cam = self._left
            ys, xs = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
            pix = np.stack([xs, ys], axis=-1).reshape(-1, 1, 2)
            if cam.has_distortion:
                rect = cv2.undistortPoints(pix, cam.K, cam.dist, R=self.R1, P=self.P1)
            else:
                H = self.P1[:, :3] @ self.R1 @ np.linalg.inv(cam.K)
                rect = cv2.perspectiveTransform(pix, H)
            self._maps["inverse"] = rect.reshape(self.height, self.width, 2).astype(np.float32)
        return self._maps["inverse"]

    def left_rays(self) -> np.ndarray:
        """Viewing direction of every original left pixel, scaled to unit rectified depth.

        Returns
        -------
        numpy.ndarray
            float32 ``H x W x 3``: ``R1^T @ [(x_r - cx) / f, (y_r - cy) / f, 1]`` in the
            left camera frame, so that the 3-D point seen at depth ``z_rect`` (rectified
            frame) is ``z_rect * left_rays()``. Cached.
        """
        if "rays" not in self._maps:
            c = self.left_rectified_coords()
            f = self.focal_px
            cx, cy = self.principal_point
            xn = (c[..., 0] - cx) / f
            yn = (c[..., 1] - cy) / f
            R = self.R1.astype(np.float32)
            rays = np.empty(c.shape[:2] + (3,), np.float32)
            for i in range(3):
                rays[..., i] = R[0, i] * xn + R[1, i] * yn + R[2, i]
            self._maps["rays"] = rays
        return self._maps["rays"]

    def sampling_maps(self, binning: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions (x, y) of every original left pixel in the rectified grid binned by
        ``binning`` (float32 ``H x W`` maps for ``cv2.remap``). Cached."""
        key = f"sample{binning}"
        if key not in self._maps:
            c = self.left_rectified_coords()
            off = (binning - 1) / 2.0
            self._maps[key] = (
                np.ascontiguousarray((c[..., 0] - off) / binning),
                np.ascontiguousarray((c[..., 1] - off) / binning),
            )
        return self._maps[key]


def _camera_key(cam: PinholeCamera) -> tuple:
    return (
        cam.width,
        cam.height,
        np.asarray(cam.K, float).tobytes(),
        np.asarray(cam.dist, float).tobytes(),
        np.asarray(cam.R, float).tobytes(),
        np.asarray(cam.C, float).tobytes(),
    )


def rectify_pair(
    left_cam: PinholeCamera, right_cam: PinholeCamera, alpha: float = 1.0
) -> Rectification:
    """Rectifying transforms of a calibrated horizontal stereo pair (``cv2.stereoRectify``).

    Results are cached per pair of cameras, so the remap tables and the inverse map are built
    once per rig.

    Parameters
    ----------
    left_cam, right_cam
        The two cameras (same image size); the right camera must lie to the right (+x) of the
        left one.
    alpha
        Free scaling of ``cv2.stereoRectify`` (1 = all pixels kept, the default as in
        :class:`~phenofuse.params.stereo.StereoParams`; 0 = valid pixels only).

    Returns
    -------
    Rectification

    Raises
    ------
    StereoInputError
        ``camera_mismatch`` (different sizes), ``not_horizontal`` (vertical pair),
        ``swapped_pair`` (right camera on the left).
    """
    key = (_camera_key(left_cam), _camera_key(right_cam), float(alpha))
    if key not in _CACHE:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = _rectify(left_cam, right_cam, float(alpha))
    return _CACHE[key]


_CACHE: dict[tuple, Rectification] = {}
_CACHE_SIZE = 2


def _rectify(left_cam: PinholeCamera, right_cam: PinholeCamera, alpha: float) -> Rectification:
    if (left_cam.width, left_cam.height) != (right_cam.width, right_cam.height):
        raise StereoInputError(
            "camera_mismatch",
            f"left camera is {left_cam.width}x{left_cam.height} px, right camera "
            f"{right_cam.width}x{right_cam.height} px",
        )
    # p_right = R @ p_left + T
    R, T = relative_pose(left_cam, right_cam)
    T = np.asarray(T, float).reshape(3, 1)
    size = (left_cam.width, left_cam.height)
    R1, R2, P1, P2, Q, roi1, roi2 = cv2.stereoRectify(
        left_cam.K,
        left_cam.dist,
        right_cam.K,
        right_cam.dist,
        size,
        R,
        T,
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=alpha,
    )
    if abs(P2[1, 3]) > abs(P2[0, 3]):
        raise StereoInputError("not_horizontal", "the stereo pair is vertical, expected left/right")
    if P2[0, 3] > 0:
        raise StereoInputError(
            "swapped_pair", "the right camera lies on the left of the left camera: swap them"
        )
    return Rectification(
        width=size[0],
        height=size[1],
        R1=R1,
        R2=R2,
        P1=P1,
        P2=P2,
        Q=Q,
        roi_left=tuple(int(v) for v in roi1),
        roi_right=tuple(int(v) for v in roi2),
        baseline_m=float(np.linalg.norm(T)),
        focal_px=float(P1[0, 0]),
        _left=left_cam,
        _right=right_cam,
    )
