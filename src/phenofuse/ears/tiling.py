"""Tiles of a capture for the detector, and boxes mapped back to the full image.

The detector finds ears best at the scale it was trained at (docs/methods/ears.md#tiling):
:func:`plan_tiling` chooses the tiles of an image so that ears reach it at that scale, from
the image size and, when known, the ground sampling distance. Modes (``[ears] tiling``):

- ``auto`` (default): :func:`plan_tiling`'s rule; overlapping tiles (or the whole image)
  rescaled so that ears reach the detector at 0.70-0.85 x the training scale, padded to the
  detector input when smaller (never enlarged by the letterbox).
- ``grid`` (thesis): the image cut into ``columns x rows`` non-overlapping tiles (2 x 2: a
  2560 x 2048 capture gives four 1280 x 1024 quarters), each resized to ``tile_resize``
  (1024 x 1024, the training tiles of the bundled model). Ears cut by a junction are joined
  later through the masks (:mod:`phenofuse.ears.masks`).
- ``overlap``: tiles of ``tile_size`` sharing ``tile_overlap`` with their neighbours, the last
  row / column aligned on the image edge (like SAHI's slicing); boxes touching an inner tile
  edge are dropped, since the ear is whole in the neighbour tile, and duplicates in the
  overlaps are merged.
- ``none``: the whole image, resized to ``tile_resize`` when given.

A forced mode that feeds ears far from the training scale is flagged
(:attr:`TilingPlan.warning`, qc ``ear_tiling_misscaled``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.ears.density import ground_sampling_mm
from phenofuse.params.ears import EarParams

__all__ = [
    "BEST_SCALE",
    "DEFAULT_INPUT_SIZE",
    "MISSCALE_FIX",
    "MIN_SCALE",
    "TRAINING_GSD_MM",
    "USABLE_SCALE",
    "Tile",
    "TilingPlan",
    "drop_edge_boxes",
    "ear_layer_gsd_mm",
    "make_tiles",
    "misscale_message",
    "overlap_starts",
    "plan_tiling",
    "tile_image",
    "tile_to_image",
]

TRAINING_GSD_MM = 0.281
"""Ground sampling of the bundled model's training tiles at the detector (mm per detector
pixel): the simulated 2560 x 2048 captures (44.3° HFOV, ear layer 0.79 m below the camera:
0.251 mm per image pixel) cut into 1280 x 1024 quarters resized to 1024 x 1024, i.e.
0.314 mm across x 0.251 mm along, geometric mean 0.281 mm. The GWHD 2020 images it was also
trained on show heads of the same size in pixels (median sqrt(w h) 79 px against 88 px)."""

BEST_SCALE = 0.85
"""Ear scale at the detector, relative to the training scale, that ``auto`` aims at: box F1
of the bundled model peaks at 0.8-0.9 on its training images (GWHD 2020 sample: 0.913 /
0.913 / 0.920 at 0.8 / 0.85 / 0.9, 0.898 at 1) and its validation captures (simulator seeds
5000-5003: 0.779 / 0.781 / 0.769, 0.753 at 1); docs/methods/ears.md#tiling."""

MIN_SCALE = 0.70
"""Smallest relative ear scale ``auto`` accepts to save tiles (F1 0.02-0.03 below the peak
on the same images)."""

USABLE_SCALE = (0.60, 1.20)
"""Relative ear scales within which F1 stays within about 0.05 of the peak (a factor
sqrt(2) either side of :data:`BEST_SCALE`); a forced tiling outside is flagged."""

DEFAULT_INPUT_SIZE = (1024, 1024)
"""Detector input (width, height) in pixels when neither the detector nor ``[ears]
input_size`` gives one."""

EAR_LAYER_PERCENTILE = 10.0
"""Percentile of the plausible depths taken as the camera to ear-layer distance before the
ears are found (ears top the canopy from heading on; on the simulator's validation captures
the 10th percentile lies within 0.03 m of the labelled ears' median depth, the median of all
depths 0.14 m below it)."""


@dataclass(frozen=True)
class Tile:
    """One tile: a region of the image and the size the detector sees.

    Attributes
    ----------
    x0, y0, x1, y1 : int
        Region in image pixels (end exclusive).
    out_width, out_height : int
        Size the region is resized to, in pixels.
    inner : tuple of bool
        Whether the left, top, right, bottom edge lies inside the image (an edge shared with
        another tile).
    canvas : tuple of int or None
        ``(width, height)`` the resized region is padded to (right and bottom, grey) before
        detection, so that the detector's letterbox does not enlarge it; None = no padding.
    """

    x0: int
    y0: int
    x1: int
    y1: int
    out_width: int
    out_height: int
    inner: tuple[bool, bool, bool, bool] = (False, False, False, False)
    canvas: tuple[int, int] | None = None

    @property
    def width(self) -> int:
        """Region width in image pixels."""
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        """Region height in image pixels."""
        return self.y1 - self.y0

    @property
    def scale_x(self) -> float:
        """Image pixels per tile pixel along x."""
        return self.width / self.out_width

    @property
    def scale_y(self) -> float:
        """Image pixels per tile pixel along y."""
        return self.height / self.out_height


@dataclass(frozen=True)
class TilingPlan:
    """The tiles of one image and the scale at which they bring ears to the detector.

    Attributes
    ----------
    requested : str
        ``[ears] tiling`` (``auto``, ``grid``, ``overlap``, ``none``).
    mode : str
        How the tiles are merged: ``grid`` (non-overlapping, junctions), ``overlap`` or
        ``none`` (one tile).
    tiles : tuple of Tile
        Row-major (top-left first).
    grid : tuple of int
        Tiles across ``(columns, rows)``.
    scale : tuple of float
        Detector pixels per image pixel ``(x, y)``, the detector's letterbox included.
    relative_scale : float
        Geometric mean of ``scale`` over the training scale: 1 = ears as large in detector
        pixels as in the training tiles (``auto`` aims at :data:`BEST_SCALE`).
    ground_sampling_mm : float or None
        Image ground sampling used (mm per image pixel); None = unknown (the image's pixels
        are then taken to be at the training scale).
    basis : str
        Where the scale came from: ``stereo`` (depth map), ``configured`` (``[ears]
        tiling_ground_sampling_mm`` or ``--gsd-mm``) or ``image_size``.
    warning : str or None
        Why a forced tiling is mis-scaled and what to set; None otherwise.
    """

    requested: str
    mode: str
    tiles: tuple[Tile, ...]
    grid: tuple[int, int]
    scale: tuple[float, float]
    relative_scale: float
    ground_sampling_mm: float | None
    basis: str
    warning: str | None = None

    def describe(self) -> str:
        """Short form for a trait's method string, e.g. ``auto:overlap_2x2@0.72x0.85``."""
        sx, sy = self.scale
        return f"{self.requested}:{self.mode}_{self.grid[0]}x{self.grid[1]}@{sx:.2f}x{sy:.2f}"

    def summary(self) -> dict:
        """JSON-able summary for ``ears.json``."""
        g = self.ground_sampling_mm
        return {
            "requested": self.requested,
            "mode": self.mode,
            "grid": [int(v) for v in self.grid],
            "n_tiles": len(self.tiles),
            "scale": [round(float(v), 4) for v in self.scale],
            "relative_scale": round(float(self.relative_scale), 4),
            "ground_sampling_mm": None if g is None else round(float(g), 4),
            "basis": self.basis,
            "warning": self.warning,
        }


def overlap_starts(length: int, tile: int, overlap: float) -> list[int]:
    """Start offsets of overlapping tiles along one axis (last tile flush with the end).

    Parameters
    ----------
    length : int
        Image size along the axis, in pixels.
    tile : int
        Tile size along the axis, in pixels.
    overlap : float
        Shared share of the tile size, in [0, 1).

    Returns
    -------
    list of int
        Increasing offsets; ``[0]`` when the tile covers the whole axis.
    """
    if tile >= length:
        return [0]
    step = max(1, int(np.floor(tile * (1.0 - overlap))))
    starts = list(range(0, length - tile, step))
    starts.append(length - tile)
    return sorted(set(starts))


def ear_layer_gsd_mm(
    depth: np.ndarray | None, width_px: int, hfov_deg: float, params: EarParams
) -> float | None:
    """Ground sampling at the ear layer from a depth map (mm per image pixel).

    The distance is the :data:`EAR_LAYER_PERCENTILE` th percentile of the depths within
    ``[ears] depth_range_m`` (the canopy top, where the ears are).

    Parameters
    ----------
    depth : numpy.ndarray or None
        float depth map (m, NaN = no value), any resolution.
    width_px : int
        Width of the RGB image (pixels).
    hfov_deg : float
        Horizontal field of view of the RGB camera (degrees).
    params : EarParams
        ``depth_range_m``, ``min_depth_pixels``.

    Returns
    -------
    float or None
        mm per image pixel; None without a depth map or with fewer than
        ``min_depth_pixels`` plausible depths.
    """
    if depth is None:
        return None
    z = np.asarray(depth, np.float64)
    lo, hi = params.depth_range_m
    z = z[np.isfinite(z) & (z >= lo) & (z <= hi)]
    if z.size < params.min_depth_pixels:
        return None
    d = float(np.percentile(z, EAR_LAYER_PERCENTILE))
    return ground_sampling_mm(width_px, hfov_deg, d)


def misscale_message(requested: str, relative_scale: float, basis: str) -> str:
    """Why a forced tiling feeds ears at a scale the detector was not trained at."""
    lo, hi = USABLE_SCALE
    way = "larger" if relative_scale > hi else "smaller"
    assumed = (
        " (no distance known: the image's pixels are taken to be at the training scale)"
        if basis == "image_size"
        else ""
    )
    return (
        f"[ears] tiling = '{requested}' brings ears to the detector {relative_scale:.2f} x as "
        f"large as in its training tiles{assumed}, {way} than the {lo:g}-{hi:g} x within which "
        f"it finds them (best {BEST_SCALE:g} x): expect missed ears and false ones"
    )


MISSCALE_FIX = (
    "set [ears] tiling = 'auto' (on the command line --tiling auto), which chooses the tiles "
    "from the image size and the distance (docs/methods/ears.md#tiling)"
)
"""What to do about a mis-scaled tiling (:func:`misscale_message`)."""


def _axis(length: int, size: int, s_ref: float, overlap: float) -> tuple[int, float]:
    """Tiles along one axis and their scale (detector px per image px) for ``auto``.

    The fewest tiles (sharing at least ``overlap`` of a tile) that keep the scale at or above
    ``MIN_SCALE * s_ref``, at the largest scale up to ``BEST_SCALE * s_ref`` they allow.
    """
    s_lo, s_best = MIN_SCALE * s_ref, BEST_SCALE * s_ref

    def s_max(n: int) -> float:  # largest scale at which n tiles of `size` cover the axis
        return size * (n - (n - 1) * overlap) / length

    n = 1
    while s_max(n) < s_lo and n < 64:
        n += 1
    return n, min(s_max(n), s_best)


def _auto_tiles(
    w: int, h: int, size: tuple[int, int], s_ref: float, overlap: float
) -> tuple[list[Tile], tuple[int, int]]:
    """``auto``'s tiles of a ``w`` x ``h`` image for a detector input ``size`` (px), the
    training scale ``s_ref`` (detector px per image px) and the least ``overlap`` share."""
    nx, sx = _axis(w, size[0], s_ref, overlap)
    ny, sy = _axis(h, size[1], s_ref, overlap)

    def spans(length: int, n: int, s: float, out: int) -> tuple[list[tuple[int, int]], int]:
        if n == 1:
            return [(0, length)], max(1, min(out, int(round(length * s))))
        t = min(length, int(round(out / s)))
        starts = np.round(np.linspace(0, length - t, n)).astype(int)
        return [(int(a), int(a) + t) for a in starts], out

    xs, ow = spans(w, nx, sx, size[0])
    ys, oh = spans(h, ny, sy, size[1])
    tiles = []
    for y0, y1 in ys:
        for x0, x1 in xs:
            inner = (x0 > 0, y0 > 0, x1 < w, y1 < h)
            tiles.append(Tile(x0, y0, x1, y1, ow, oh, inner, (size[0], size[1])))
    return tiles, (nx, ny)


def _fixed_tiles(w: int, h: int, params: EarParams) -> tuple[list[Tile], tuple[int, int]]:
    resize = params.tile_resize

    def out_size(tw: int, th: int) -> tuple[int, int]:
        return (tw, th) if resize is None else (int(resize[0]), int(resize[1]))

    if params.tiling == "none":
        return [Tile(0, 0, w, h, *out_size(w, h))], (1, 1)
    tiles: list[Tile] = []
    if params.tiling == "grid":
        cols, rows = params.tile_grid
        xs = np.round(np.linspace(0, w, cols + 1)).astype(int)
        ys = np.round(np.linspace(0, h, rows + 1)).astype(int)
        for j in range(rows):
            for i in range(cols):
                x0, x1, y0, y1 = int(xs[i]), int(xs[i + 1]), int(ys[j]), int(ys[j + 1])
                if x1 <= x0 or y1 <= y0:
                    continue
                inner = (i > 0, j > 0, i < cols - 1, j < rows - 1)
                tiles.append(Tile(x0, y0, x1, y1, *out_size(x1 - x0, y1 - y0), inner))
        return tiles, (int(cols), int(rows))
    tw, th = min(params.tile_size[0], w), min(params.tile_size[1], h)
    xs = overlap_starts(w, tw, params.tile_overlap)
    ys = overlap_starts(h, th, params.tile_overlap)
    for y0 in ys:
        for x0 in xs:
            inner = (x0 > 0, y0 > 0, x0 + tw < w, y0 + th < h)
            tiles.append(Tile(x0, y0, x0 + tw, y0 + th, *out_size(tw, th), inner))
    return tiles, (len(xs), len(ys))


def _detector_scale(tile: Tile, size: tuple[int, int]) -> tuple[float, float]:
    """Detector px per image px of a tile, the letterbox into ``size`` included."""
    if tile.canvas is not None:
        r = 1.0
    else:
        r = min(size[0] / tile.out_width, size[1] / tile.out_height)
    return r / tile.scale_x, r / tile.scale_y


def plan_tiling(
    shape: tuple[int, ...],
    params: EarParams,
    input_size: tuple[int, int] | None = None,
    gsd_mm: float | None = None,
    gsd_basis: str = "stereo",
) -> TilingPlan:
    """Tiles of an image for ``params.tiling``, and the scale they bring ears to.

    The rule of ``auto`` (docs/methods/ears.md#tiling): the scale is referred to the
    training tiles, ``s_ref = gsd / TRAINING_GSD_MM`` detector px per image px when the
    ground sampling is known, else 1 (the image's pixels taken to be at the training scale,
    as GWHD's are). Along each axis, the fewest tiles (sharing at least ``tile_overlap`` of
    a tile) that keep the scale at or above ``MIN_SCALE * s_ref``, at the largest scale up
    to ``BEST_SCALE * s_ref`` those tiles allow; one tile on both axes is the whole image.
    Tiles smaller than the detector input are padded, not enlarged.

    Parameters
    ----------
    shape : tuple of int
        Image shape ``(H, W, ...)``.
    params : EarParams
        ``tiling``, ``tile_overlap`` (``auto``: the least overlap), ``tiling_ground_sampling_mm``
        and, for the fixed modes, ``tile_grid``, ``tile_resize``, ``tile_size``.
    input_size : tuple of int, optional
        Detector input ``(width, height)`` in pixels; None = ``params.input_size``, else
        :data:`DEFAULT_INPUT_SIZE`.
    gsd_mm : float, optional
        Ground sampling of the image at the ear layer (mm per image pixel), e.g. from the
        stereo depth (:func:`ear_layer_gsd_mm`); None = ``params.tiling_ground_sampling_mm``,
        else unknown.
    gsd_basis : str
        Where ``gsd_mm`` came from (recorded in :attr:`TilingPlan.basis`).

    Returns
    -------
    TilingPlan
    """
    h, w = int(shape[0]), int(shape[1])
    if input_size is None:
        input_size = tuple(params.input_size) if params.input_size else DEFAULT_INPUT_SIZE
    size = (int(input_size[0]), int(input_size[1]))
    if gsd_mm is None and params.tiling_ground_sampling_mm is not None:
        gsd_mm, gsd_basis = float(params.tiling_ground_sampling_mm), "configured"
    basis = gsd_basis if gsd_mm is not None else "image_size"
    s_ref = 1.0 if gsd_mm is None else float(gsd_mm) / TRAINING_GSD_MM
    if params.tiling == "auto" and s_ref > params.tiling_max_enlargement:
        # ears this far away: auto enlarges no further (a forced mode is judged uncapped)
        s_ref, basis = float(params.tiling_max_enlargement), f"{basis},capped"
    if params.tiling == "auto":
        tiles, grid = _auto_tiles(w, h, size, s_ref, params.tile_overlap)
        mode = "none" if len(tiles) == 1 else "overlap"
    else:
        tiles, grid = _fixed_tiles(w, h, params)
        mode = params.tiling if len(tiles) > 1 or params.tiling != "overlap" else "none"
    sx, sy = _detector_scale(tiles[0], size)
    rel = math.sqrt(sx * sy) / s_ref
    warning = None
    if params.tiling != "auto" and not USABLE_SCALE[0] <= rel <= USABLE_SCALE[1]:
        warning = f"{misscale_message(params.tiling, rel, basis)}; {MISSCALE_FIX}"
    return TilingPlan(
        params.tiling, mode, tuple(tiles), grid, (sx, sy), rel, gsd_mm, basis, warning
    )


def make_tiles(
    shape: tuple[int, ...],
    params: EarParams,
    input_size: tuple[int, int] | None = None,
    gsd_mm: float | None = None,
) -> list[Tile]:
    """Tiles of an image of ``shape`` for ``params.tiling`` (:func:`plan_tiling`'s tiles).

    Parameters
    ----------
    shape : tuple of int
        Image shape ``(H, W, ...)``.
    params : EarParams
        ``tiling``, ``tile_grid``, ``tile_resize``, ``tile_size``, ``tile_overlap``.
    input_size : tuple of int, optional
        Detector input ``(width, height)`` (``auto``).
    gsd_mm : float, optional
        Ground sampling at the ear layer, mm per image pixel (``auto``).

    Returns
    -------
    list of Tile
        Row-major order (top-left first).
    """
    return list(plan_tiling(shape, params, input_size, gsd_mm).tiles)


def tile_image(image: np.ndarray, tile: Tile, pad_value: float = 114) -> np.ndarray:
    """The tile's region of ``image``, resized to the tile's detector size and padded to its
    canvas (right and bottom, ``pad_value``) when it has one.

    Uses area averaging when shrinking and bilinear interpolation when enlarging.
    """
    crop = image[tile.y0 : tile.y1, tile.x0 : tile.x1]
    if (tile.out_width, tile.out_height) == (tile.width, tile.height):
        out = np.ascontiguousarray(crop)
    else:
        shrink = tile.out_width * tile.out_height < tile.width * tile.height
        interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
        out = cv2.resize(crop, (tile.out_width, tile.out_height), interpolation=interp)
    if tile.canvas is None:
        return out
    cw, ch = tile.canvas
    pad_b, pad_r = max(0, ch - out.shape[0]), max(0, cw - out.shape[1])
    if pad_b or pad_r:
        value = (pad_value,) * (out.shape[2] if out.ndim == 3 else 1)
        out = cv2.copyMakeBorder(out, 0, pad_b, 0, pad_r, cv2.BORDER_CONSTANT, value=value)
    return out


def tile_to_image(boxes: np.ndarray, tile: Tile) -> np.ndarray:
    """Map ``(N, 5)`` boxes from tile (detector) pixels to image pixels, clipped to the tile.

    Boxes whose centre lies in a padded tile's padding are dropped.
    """
    b = np.array(boxes, np.float64, copy=True).reshape(-1, 5)
    if tile.canvas is not None and len(b):
        cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        b = b[(cx < tile.out_width) & (cy < tile.out_height)]
    b[:, [0, 2]] = np.clip(b[:, [0, 2]] * tile.scale_x + tile.x0, tile.x0, tile.x1)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]] * tile.scale_y + tile.y0, tile.y0, tile.y1)
    return b


def drop_edge_boxes(boxes: np.ndarray, tile: Tile, margin: float) -> np.ndarray:
    """Drop image-pixel boxes that touch an inner edge of ``tile`` within ``margin`` px."""
    b = np.asarray(boxes, np.float64).reshape(-1, 5)
    left, top, right, bottom = tile.inner
    cut = np.zeros(len(b), bool)
    if left:
        cut |= b[:, 0] <= tile.x0 + margin
    if top:
        cut |= b[:, 1] <= tile.y0 + margin
    if right:
        cut |= b[:, 2] >= tile.x1 - margin
    if bottom:
        cut |= b[:, 3] >= tile.y1 - margin
    return b[~cut]
