"""Tiles of a capture for the detector, and boxes mapped back to the full image.

- ``grid`` (thesis): the image cut into ``columns x rows`` non-overlapping tiles (2 x 2: a
  2560 x 2048 capture gives four 1280 x 1024 quarters), each resized to ``tile_resize``
  (1024 x 1024, so ears match the GWHD scale the model was trained at). Ears cut by a junction
  are joined later through the masks (:mod:`phenofuse.ears.masks`).
- ``overlap``: tiles of ``tile_size`` sharing ``tile_overlap`` with their neighbours, the last
  row / column aligned on the image edge (like SAHI's slicing); boxes touching an inner tile
  edge are dropped, since the ear is whole in the neighbour tile, and duplicates in the
  overlaps are merged.
- ``none``: the whole image, resized to ``tile_resize`` when given.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.params.ears import EarParams

__all__ = ["Tile", "drop_edge_boxes", "make_tiles", "overlap_starts", "tile_image", "tile_to_image"]


@dataclass(frozen=True)
class Tile:
    """One tile: a region of the image and the size the detector sees.

    Attributes
    ----------
    x0, y0, x1, y1 : int
        Region in image pixels (end exclusive).
    out_width, out_height : int
        Size of the (resized) tile given to the detector, in pixels.
    inner : tuple of bool
        Whether the left, top, right, bottom edge lies inside the image (an edge shared with
        another tile).
    """

    x0: int
    y0: int
    x1: int
    y1: int
    out_width: int
    out_height: int
    inner: tuple[bool, bool, bool, bool] = (False, False, False, False)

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


def make_tiles(shape: tuple[int, ...], params: EarParams) -> list[Tile]:
    """Tiles of an image of ``shape`` for ``params.tiling``.

    Parameters
    ----------
    shape : tuple of int
        Image shape ``(H, W, ...)``.
    params : EarParams
        ``tiling``, ``tile_grid``, ``tile_resize``, ``tile_size``, ``tile_overlap``.

    Returns
    -------
    list of Tile
        Row-major order (top-left first).
    """
    h, w = int(shape[0]), int(shape[1])
    resize = params.tile_resize
    tiles: list[Tile] = []

    def out_size(tw: int, th: int) -> tuple[int, int]:
        return (tw, th) if resize is None else (int(resize[0]), int(resize[1]))

    if params.tiling == "none":
        return [Tile(0, 0, w, h, *out_size(w, h))]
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
        return tiles
    tw, th = min(params.tile_size[0], w), min(params.tile_size[1], h)
    xs = overlap_starts(w, tw, params.tile_overlap)
    ys = overlap_starts(h, th, params.tile_overlap)
    for y0 in ys:
        for x0 in xs:
            inner = (x0 > 0, y0 > 0, x0 + tw < w, y0 + th < h)
            tiles.append(Tile(x0, y0, x0 + tw, y0 + th, *out_size(tw, th), inner))
    return tiles


def tile_image(image: np.ndarray, tile: Tile) -> np.ndarray:
    """The tile's region of ``image``, resized to the tile's detector size.

    Uses area averaging when shrinking and bilinear interpolation when enlarging.
    """
    crop = image[tile.y0 : tile.y1, tile.x0 : tile.x1]
    if (tile.out_width, tile.out_height) == (tile.width, tile.height):
        return np.ascontiguousarray(crop)
    shrink = tile.out_width * tile.out_height < tile.width * tile.height
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(crop, (tile.out_width, tile.out_height), interpolation=interp)


def tile_to_image(boxes: np.ndarray, tile: Tile) -> np.ndarray:
    """Map ``(N, 5)`` boxes from tile (detector) pixels to image pixels, clipped to the tile."""
    b = np.array(boxes, np.float64, copy=True).reshape(-1, 5)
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
