"""Tile masks assembled into the capture's ear mask; junction fill; count correction.

Thesis Ch. V §4.2.1 and §4.3.1: the box masks of each tile form the tile mask; the tile masks
are placed back into the full image; ear parts cut by a tile junction rarely meet to the
pixel, so "pixels lying in a 10 pixel range between two ear pixels from either side of a
junction" join the mask. The box count of the tiles counts a cut ear twice; the number of
excess parts is ``objects in the tile masks − objects in the assembled mask``, and the
corrected count subtracts it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.ears.segment import BoxMask
from phenofuse.ears.tiling import Tile

__all__ = [
    "AssembledMask",
    "assemble_masks",
    "count_objects",
    "fill_junction",
    "junction_lines",
    "label_objects",
]


@dataclass(frozen=True)
class AssembledMask:
    """The capture's ear mask and its object counts.

    Attributes
    ----------
    mask : numpy.ndarray
        bool H x W ear pixels (accepted box masks, junction gaps filled).
    labels : numpy.ndarray
        int32 H x W, 0 background, 1..n_objects one label per ear object (connected part).
    tile_objects : tuple of int
        Objects in each tile's own mask, in tile order.
    n_objects : int
        Objects in the assembled mask.
    n_filled : int
        Pixels added by the junction fill.
    """

    mask: np.ndarray
    labels: np.ndarray
    tile_objects: tuple[int, ...]
    n_objects: int
    n_filled: int

    @property
    def excess_parts(self) -> int:
        """Ear parts counted twice across junctions: sum of tile objects − assembled objects."""
        return int(sum(self.tile_objects)) - self.n_objects


def label_objects(mask: np.ndarray, connectivity: int = 2) -> tuple[int, np.ndarray]:
    """Connected ear objects: ``(n, labels)``, labels int32 (0 background, 1..n)."""
    n, lab = cv2.connectedComponents(
        np.ascontiguousarray(mask, dtype=np.uint8),
        connectivity=8 if connectivity == 2 else 4,
        ltype=cv2.CV_32S,
    )
    return int(n) - 1, lab


def count_objects(mask: np.ndarray, connectivity: int = 2) -> int:
    """Number of connected ear objects in a bool mask."""
    return label_objects(mask, connectivity)[0]


def junction_lines(tiles: Sequence[Tile]) -> tuple[list[tuple[int, int, int]], ...]:
    """Tile junctions of a non-overlapping tiling.

    Returns
    -------
    vertical : list of (x, y0, y1)
        A junction between columns ``x - 1`` and ``x``, over rows ``y0:y1``.
    horizontal : list of (y, x0, x1)
        A junction between rows ``y - 1`` and ``y``, over columns ``x0:x1``.
    """
    vertical, horizontal = set(), set()
    for t in tiles:
        if t.inner[0]:
            vertical.add((t.x0, t.y0, t.y1))
        if t.inner[1]:
            horizontal.add((t.y0, t.x0, t.x1))
    return sorted(vertical), sorted(horizontal)


def _fill_vertical(mask: np.ndarray, x: int, y0: int, y1: int, gap: int) -> int:
    """Fill, on rows y0:y1, the pixels between the nearest ear pixel left of column x and the
    nearest right of it (from column x) when at most ``gap`` pixels lie between them."""
    w = mask.shape[1]
    if gap <= 0 or x <= 0 or x >= w:
        return 0
    k = gap + 1
    left = mask[y0:y1, max(0, x - k) : x]
    right = mask[y0:y1, x : min(w, x + k)]
    if left.shape[1] == 0 or right.shape[1] == 0:
        return 0
    has_l, has_r = left.any(axis=1), right.any(axis=1)
    xl = x - 1 - np.argmax(left[:, ::-1], axis=1)  # nearest ear pixel left of the junction
    xr = x + np.argmax(right, axis=1)  # nearest ear pixel right of it
    rows = np.nonzero(has_l & has_r & (xr - xl - 1 <= gap) & (xr - xl > 1))[0]
    filled = 0
    for r in rows:
        seg = mask[y0 + r, xl[r] + 1 : xr[r]]
        filled += int((~seg).sum())
        seg[:] = True
    return filled


def fill_junction(mask: np.ndarray, tiles: Sequence[Tile], gap_px: int) -> tuple[np.ndarray, int]:
    """Join ear parts across tile junctions.

    On every row crossing a vertical junction (every column crossing a horizontal one), the
    pixels between the nearest ear pixel on one side and the nearest on the other become ear
    pixels when at most ``gap_px`` pixels separate them.

    Parameters
    ----------
    mask : numpy.ndarray
        bool H x W assembled ear mask.
    tiles : sequence of Tile
        The non-overlapping tiles (their inner edges are the junctions).
    gap_px : int
        Largest gap filled, in pixels (thesis: 10).

    Returns
    -------
    mask : numpy.ndarray
        bool H x W copy with the gaps filled.
    n_filled : int
        Pixels added.
    """
    out = np.array(mask, dtype=bool, copy=True)
    vertical, horizontal = junction_lines(tiles)
    n = 0
    for x, y0, y1 in vertical:
        n += _fill_vertical(out, x, y0, y1, gap_px)
    if horizontal:
        t = out.T  # a view: filling it fills out
        for y, x0, x1 in horizontal:
            n += _fill_vertical(t, y, x0, x1, gap_px)
    return out, n


def assemble_masks(
    shape: tuple[int, ...],
    box_masks: Sequence[BoxMask],
    box_tiles: Sequence[int] | np.ndarray,
    tiles: Sequence[Tile],
    junction_fill_px: int = 10,
    connectivity: int = 2,
    junctions: bool = True,
) -> AssembledMask:
    """Tile masks from the accepted box masks, the assembled mask, and the object counts.

    Parameters
    ----------
    shape : tuple of int
        Image shape ``(H, W, ...)``.
    box_masks : sequence of BoxMask
        One per box (rejected ones add nothing).
    box_tiles : sequence of int
        Tile index of each box (its mask lies inside that tile).
    tiles : sequence of Tile
        The tiles.
    junction_fill_px : int
        Largest gap filled across a junction (pixels).
    connectivity : {1, 2}
        Pixel connectivity of ear objects.
    junctions : bool
        Whether the tiles are non-overlapping (grid) so junctions exist; when False the whole
        image is one region and no junction is filled.

    Returns
    -------
    AssembledMask
    """
    h, w = int(shape[0]), int(shape[1])
    n_regions = len(tiles) if junctions else 1
    region_masks = [np.zeros((h, w), bool) for _ in range(n_regions)]
    for bm, t in zip(box_masks, box_tiles, strict=True):
        if not bm.accepted:
            continue
        hh, ww = bm.mask.shape
        target = region_masks[int(t) if junctions else 0]
        target[bm.y0 : bm.y0 + hh, bm.x0 : bm.x0 + ww] |= bm.mask
    tile_objects = []
    full = np.zeros((h, w), bool)
    for i, m in enumerate(region_masks):
        if junctions:
            t = tiles[i]
            tile_objects.append(count_objects(m[t.y0 : t.y1, t.x0 : t.x1], connectivity))
        else:
            tile_objects.append(count_objects(m, connectivity))
        full |= m
    n_filled = 0
    if junctions and junction_fill_px > 0:
        full, n_filled = fill_junction(full, tiles, junction_fill_px)
    n_obj, labels = label_objects(full, connectivity)
    return AssembledMask(full, labels, tuple(tile_objects), n_obj, n_filled)
