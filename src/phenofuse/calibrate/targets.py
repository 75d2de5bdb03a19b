"""Calibration targets: chessboard corners and heated-disk centroids (docs/methods/calibration.md).

* Chessboard (thesis: 10 x 7 squares of 24 or 26 mm): corners by
  ``cv2.findChessboardCornersSB`` (sub-pixel accurate), else the classic detector refined by
  ``cv2.cornerSubPix``.
* Heated-disk target (thesis Ch. III §5.2, Ch. VI §4.3): twelve 4-cm black disks in 3 rows
  of 4 on a 36 x 28 cm white plate, 4 cm between disks and from disks to the plate's edges
  (so the centres are 8 cm apart). The disks are dark in visible / NIR images and, heated on
  a cold plate, warm (bright) in thermal images. Key points are the disks' intensity-weighted
  centroids, which heat diffusion blurs but does not move.

Point order (both targets): row by row, x fastest, in the target's own frame; of the
orderings a symmetric grid allows, the one whose first point is nearest the image's top-left
corner is returned, so every camera of a rig numbers the points the same way.

Target frame: x to the right along the rows, y down the columns, z into the target, origin
at the plate's (board's) top-left corner; metres.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera


@dataclass(frozen=True)
class ChessboardTarget:
    """A chessboard of ``squares_x`` x ``squares_y`` squares of side ``square_mm``.

    Its inner corners (the key points) form a ``(squares_x - 1) x (squares_y - 1)`` grid.
    """

    squares_x: int = 10
    squares_y: int = 7
    square_mm: float = 26.0

    @property
    def pattern_size(self) -> tuple[int, int]:
        """Inner corners per row and per column (OpenCV ``patternSize``)."""
        return self.squares_x - 1, self.squares_y - 1

    def object_points(self) -> np.ndarray:
        """Inner corners in the target frame (N x 3 float32, m), row by row."""
        cols, rows = self.pattern_size
        s = self.square_mm / 1000.0
        ys, xs = np.mgrid[1 : rows + 1, 1 : cols + 1]
        pts = np.column_stack([xs.ravel() * s, ys.ravel() * s, np.zeros(xs.size)])
        return pts.astype(np.float32)

    def image(
        self, px_per_mm: float = 2.0, margin_squares: float = 1.0
    ) -> tuple[np.ndarray, float]:
        """Picture of the board (float32, white 1 / black 0) for rendering.

        Returns
        -------
        image : numpy.ndarray
            The board with a white margin of ``margin_squares`` squares.
        origin_mm : float
            Target-frame coordinate (mm, both axes) of the image's top-left edge.
        """
        m = margin_squares * self.square_mm
        w = int(round((self.squares_x * self.square_mm + 2 * m) * px_per_mm))
        h = int(round((self.squares_y * self.square_mm + 2 * m) * px_per_mm))
        ys, xs = np.mgrid[0:h, 0:w]
        bx = ((xs + 0.5) / px_per_mm - m) / self.square_mm
        by = ((ys + 0.5) / px_per_mm - m) / self.square_mm
        inside = (bx >= 0) & (bx < self.squares_x) & (by >= 0) & (by < self.squares_y)
        black = inside & ((np.floor(bx) + np.floor(by)) % 2 == 0)
        return np.where(black, 0.0, 1.0).astype(np.float32), -m


@dataclass(frozen=True)
class DiskTarget:
    """The heated-disk target: ``rows`` x ``cols`` disks on a plate.

    Attributes
    ----------
    rows, cols : int
        Disks per column and per row (thesis: 3 x 4).
    diameter_mm : float
        Disk diameter (thesis: 40 mm).
    gap_mm : float
        Distance between neighbouring disks' edges, and from the outer disks to the plate's
        edges (thesis: 40 mm), so the plate is 360 x 280 mm.
    """

    rows: int = 3
    cols: int = 4
    diameter_mm: float = 40.0
    gap_mm: float = 40.0

    @property
    def pitch_mm(self) -> float:
        """Distance between neighbouring disk centres (mm)."""
        return self.diameter_mm + self.gap_mm

    @property
    def plate_mm(self) -> tuple[float, float]:
        """Plate width and height (mm)."""
        return (
            self.cols * self.diameter_mm + (self.cols + 1) * self.gap_mm,
            self.rows * self.diameter_mm + (self.rows + 1) * self.gap_mm,
        )

    def object_points(self) -> np.ndarray:
        """Disk centres in the target frame (N x 3 float32, m), row by row."""
        first = self.gap_mm + self.diameter_mm / 2
        ys, xs = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.column_stack(
            [
                (first + xs.ravel() * self.pitch_mm) / 1000.0,
                (first + ys.ravel() * self.pitch_mm) / 1000.0,
                np.zeros(xs.size),
            ]
        )
        return pts.astype(np.float32)

    def image(
        self, px_per_mm: float = 2.0, disk_value: float = 0.05, plate_value: float = 0.95
    ) -> tuple[np.ndarray, float]:
        """Picture of the plate (float32) for rendering; disks at ``disk_value``.

        Returns the image and the target-frame coordinate (mm) of its top-left edge (0).
        """
        w_mm, h_mm = self.plate_mm
        w, h = int(round(w_mm * px_per_mm)), int(round(h_mm * px_per_mm))
        ys, xs = np.mgrid[0:h, 0:w]
        x_mm, y_mm = (xs + 0.5) / px_per_mm, (ys + 0.5) / px_per_mm
        img = np.full((h, w), plate_value, np.float32)
        for cx, cy, _ in self.object_points() * 1000.0:
            img[(x_mm - cx) ** 2 + (y_mm - cy) ** 2 <= (self.diameter_mm / 2) ** 2] = disk_value
        return img, 0.0


Target = ChessboardTarget | DiskTarget


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Grey uint8 image from any grey / RGB image (percentile stretch 0.5-99.5 % for
    non-uint8 input)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
        if np.asarray(image).dtype == np.uint8:
            return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if img.dtype == np.uint8:
        return img
    v = img.astype(np.float32)
    lo, hi = np.nanpercentile(v, [0.5, 99.5])
    if hi <= lo:
        hi = lo + 1.0
    return np.clip(np.rint((v - lo) * 255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def _consistent_order(points: np.ndarray) -> np.ndarray:
    """Reverse a grid's point list (a 180° turn of its numbering) when its first point is
    farther from the image's top-left corner than its last one."""
    first, last = points[0], points[-1]
    return points[::-1].copy() if first.sum() > last.sum() else points


def find_chessboard_corners(image: np.ndarray, target: ChessboardTarget) -> np.ndarray | None:
    """Inner corners of a chessboard, sub-pixel accurate.

    Parameters
    ----------
    image
        Grey or RGB image, any dtype.
    target
        The board.

    Returns
    -------
    numpy.ndarray or None
        float32 N x 2 corner positions (px), ordered as :meth:`ChessboardTarget.object_points`
        (see the module's note on ordering); None when the board is not found.
    """
    grey = to_uint8(image)
    size = target.pattern_size
    # plain SB first (fast, ~0.05 px on rendered boards); exhaustive search as a fallback
    found, corners = cv2.findChessboardCornersSB(grey, size, flags=0)
    if not found:
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
        found, corners = cv2.findChessboardCornersSB(grey, size, flags=flags)
    if not found:
        found, corners = cv2.findChessboardCorners(
            grey, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
        corners = cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1), criteria)
    return _consistent_order(corners.reshape(-1, 2).astype(np.float32))


def _grid_order(points: np.ndarray, rows: int, cols: int) -> np.ndarray | None:
    """Order ``rows * cols`` points of a (perspective-distorted) grid row by row.

    The grid's four corners are the convex-hull points spanning the largest quadrilateral;
    a homography from them onto integer grid positions numbers every point. The numbering
    keeps the target's handedness (x then y turning clockwise in the image) and, of the
    symmetric alternatives, starts nearest the image's top-left corner.
    """
    n = rows * cols
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
    if len(hull) < 4:
        return None
    best, quad = -1.0, None
    for combo in itertools.combinations(range(len(hull)), 4):
        q = hull[list(combo)]
        area = abs(cv2.contourArea(q))
        if area > best:
            best, quad = area, q
    # orient the quadrilateral clockwise in image coordinates (y down)
    a, b = quad[1] - quad[0], quad[3] - quad[0]
    if a[0] * b[1] - a[1] * b[0] < 0:
        quad = quad[::-1]
    candidates = []
    dst = np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], np.float32)
    for shift in range(4):
        c = np.roll(quad, -shift, axis=0).astype(np.float32)
        H = cv2.getPerspectiveTransform(c, dst)
        g = cv2.perspectiveTransform(points.reshape(-1, 1, 2).astype(np.float32), H)
        g = g.reshape(-1, 2)
        idx = np.rint(g)
        if np.max(np.abs(g - idx)) > 0.3:
            continue
        ix, iy = idx[:, 0].astype(int), idx[:, 1].astype(int)
        if ix.min() < 0 or iy.min() < 0 or ix.max() >= cols or iy.max() >= rows:
            continue
        flat = iy * cols + ix
        if len(np.unique(flat)) != n:
            continue
        ordered = np.empty_like(points)
        ordered[flat] = points
        candidates.append(ordered)
    if not candidates:
        return None
    return min(candidates, key=lambda p: float(p[0].sum()))


def find_disk_centroids(
    image: np.ndarray,
    target: DiskTarget,
    polarity: Literal["dark", "bright"] = "dark",
    min_area_px: float = 12.0,
) -> np.ndarray | None:
    """Intensity-weighted centroids of the heated-disk target's disks.

    Parameters
    ----------
    image
        Grey or RGB image (visible / NIR: dark disks) or a thermal image (°C or DN: warm
        disks), any dtype.
    target
        The disk target.
    polarity
        ``"dark"`` for disks darker than the plate (visible, NIR), ``"bright"`` for disks
        warmer / brighter (thermal).
    min_area_px
        Smallest disk area considered (px).

    Returns
    -------
    numpy.ndarray or None
        float32 N x 2 centroids (px) ordered as :meth:`DiskTarget.object_points`; None when
        the expected number of disks is not found or they do not form the grid.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
    v = img.astype(np.float32)
    lo, hi = np.nanpercentile(v, [0.5, 99.5])
    if not hi > lo:
        return None
    v = np.clip((v - lo) / (hi - lo), 0.0, 1.0)
    if polarity == "dark":
        v = 1.0 - v
    v8 = np.rint(cv2.GaussianBlur(v, (0, 0), 1.0) * 255).astype(np.uint8)
    thr, binary = cv2.threshold(v8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    H, W = binary.shape
    blobs = []
    for i in range(1, n):
        x, y, w, h, area = stats[i]
        if area < min_area_px or x == 0 or y == 0 or x + w >= W or y + h >= H:
            continue
        fill = area / float(w * h)
        if not (0.55 <= fill <= 0.95) or max(w, h) > 3 * min(w, h):
            continue
        blobs.append(i)
    need = target.rows * target.cols
    if len(blobs) < need:
        return None
    if len(blobs) > need:
        # keep the group of blobs whose areas agree best (the disks share one size)
        areas = np.log([stats[i, cv2.CC_STAT_AREA] for i in blobs])
        order = np.argsort(areas)
        spans = [areas[order[k + need - 1]] - areas[order[k]] for k in range(len(blobs) - need + 1)]
        k = int(np.argmin(spans))
        blobs = [blobs[j] for j in order[k : k + need]]
    background = thr / 255.0
    centres = []
    for i in blobs:
        x, y, w, h, _ = stats[i]
        pad = max(2, int(0.5 * max(w, h)))
        x0, y0 = max(0, x - pad), max(0, y - pad)
        x1, y1 = min(W, x + w + pad), min(H, y + h + pad)
        own = (labels[y0:y1, x0:x1] == i).astype(np.uint8)
        region = cv2.dilate(own, np.ones((2 * pad + 1, 2 * pad + 1), np.uint8)).astype(bool)
        other = (labels[y0:y1, x0:x1] > 0) & ~own.astype(bool)
        region &= ~cv2.dilate(other.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        wgt = np.where(region, np.maximum(v[y0:y1, x0:x1] - background, 0.0), 0.0)
        s = wgt.sum()
        if s <= 0:
            return None
        yy, xx = np.mgrid[y0:y1, x0:x1]
        centres.append(((wgt * xx).sum() / s, (wgt * yy).sum() / s))
    return _grid_order(np.asarray(centres, np.float32), target.rows, target.cols)


def detect_target(
    image: np.ndarray, target: Target, polarity: Literal["dark", "bright"] = "dark"
) -> np.ndarray | None:
    """Key points of any target (chessboard corners or disk centroids), or None."""
    if isinstance(target, ChessboardTarget):
        return find_chessboard_corners(image, target)
    return find_disk_centroids(image, target, polarity)


def render_target(
    camera: PinholeCamera,
    target_image: np.ndarray,
    origin_mm: float,
    px_per_mm: float,
    rotation: np.ndarray,
    position: np.ndarray,
    background: float = 0.5,
    rays: np.ndarray | None = None,
) -> np.ndarray:
    """Render a planar target into a camera (per-pixel ray-plane intersection).

    Used to build calibration images with known geometry (tests, simulator).

    Parameters
    ----------
    camera
        The camera (lens distortion honoured).
    target_image
        Picture of the target (float32), e.g. from :meth:`ChessboardTarget.image`.
    origin_mm
        Target-frame coordinate (mm) of the picture's top-left edge.
    px_per_mm
        Picture resolution.
    rotation, position
        Pose of the target: ``p_rig = rotation @ p_target + position`` (m).
    background
        Value where the target is not seen.
    rays
        Optional precomputed ``camera.rays(camera.pixel_grid())`` (H*W x 3), reused across
        views.

    Returns
    -------
    numpy.ndarray
        float32 ``H x W`` image.
    """
    if rays is None:
        rays = camera.rays(camera.pixel_grid())
    R = np.asarray(rotation, float)
    t0 = np.asarray(position, float)
    n = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((t0 - camera.C) @ n) / (rays @ n)
    X = camera.C + t[:, None] * rays
    local = (X - t0) @ R  # target frame, m
    u = ((local[:, 0] * 1000.0 - origin_mm) * px_per_mm - 0.5).astype(np.float32)
    v = ((local[:, 1] * 1000.0 - origin_mm) * px_per_mm - 0.5).astype(np.float32)
    u[~(t > 0)] = -1e6
    v[~(t > 0)] = -1e6
    shape = (camera.height, camera.width)
    return cv2.remap(
        target_image,
        u.reshape(shape),
        v.reshape(shape),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float(background),
    )
