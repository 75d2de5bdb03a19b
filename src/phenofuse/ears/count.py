"""The ear stage of one capture: tiles → detections → masks → corrected count → density.

:func:`detect_ears` runs a detector over the tiles of an RGB image and merges the boxes;
:func:`ears_capture` adds the box masks, the assembled mask with the junction fill, the
junction-corrected count and the ear density (docs/methods/ears.md#ear-count,
#ear-density). Both are pure: arrays and typed
parameters in, a small dataclass out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from phenofuse.ears.density import EarDensity, ear_density
from phenofuse.ears.detector import (
    EarDetector,
    EarImageError,
    EarModelError,
    check_image,
    empty_boxes,
)
from phenofuse.ears.masks import AssembledMask, assemble_masks
from phenofuse.ears.merge import merge_boxes, nms
from phenofuse.ears.segment import BoxMask, segment_boxes
from phenofuse.ears.tiling import (
    Tile,
    TilingPlan,
    drop_edge_boxes,
    ear_layer_gsd_mm,
    plan_tiling,
    tile_image,
    tile_to_image,
)
from phenofuse.params.ears import EarParams

__all__ = [
    "Detections",
    "EarResult",
    "detect_ears",
    "detector_input_size",
    "ears_capture",
    "to_uint8",
]


def to_uint8(rgb: np.ndarray, bit_depth: int | None = None) -> tuple[np.ndarray, tuple[str, ...]]:
    """An RGB image as uint8 for the detector.

    Parameters
    ----------
    rgb : numpy.ndarray
        H x W x 3 RGB (H x W x 4: the alpha channel is dropped), uint8, a wider integer type
        at ``bit_depth`` bits, or float in [0, 1].
    bit_depth : int, optional
        Bits per sample of integer input; None = 8 for uint8, else the smallest of
        10, 12, 14, 16 bits holding the image maximum (flagged in qc).

    Returns
    -------
    image : numpy.ndarray
        uint8 H x W x 3.
    qc : tuple of str
        ``ear_bit_depth_guessed:<bits>`` when the depth was inferred from the data.

    Raises
    ------
    EarImageError
        Not an H x W x 3 (or 4) image.
    """
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.size == 0:
        raise EarImageError(f"expected an RGB image H x W x 3, got shape {a.shape}")
    a = a[..., :3]
    qc: tuple[str, ...] = ()
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a), qc
    if np.issubdtype(a.dtype, np.floating):
        return np.round(np.clip(np.nan_to_num(a), 0.0, 1.0) * 255.0).astype(np.uint8), qc
    if not np.issubdtype(a.dtype, np.integer):
        raise EarImageError(f"unsupported image dtype {a.dtype}")
    if bit_depth is None:
        peak = int(a.max())
        bit_depth = next((b for b in (10, 12, 14, 16) if peak < 2**b), 16)
        qc = (f"ear_bit_depth_guessed:{bit_depth}",)
    full = float(2**bit_depth - 1)
    out = np.round(np.clip(a.astype(np.float32), 0, full) * (255.0 / full)).astype(np.uint8)
    return out, qc


@dataclass(frozen=True)
class Detections:
    """Merged ear boxes of one image.

    Attributes
    ----------
    boxes : numpy.ndarray
        float64 ``(N, 5)`` ``x0, y0, x1, y1, score`` in image pixels, by descending score.
    tile_index : numpy.ndarray
        int ``(N,)`` tile holding each box's centre (grid mode; 0 otherwise).
    tiles : tuple of Tile
    tile_counts : tuple of int
        Boxes per tile (grid mode: their sum is the uncorrected count).
    prob : numpy.ndarray or None
        float32 H x W ear probability from the detector's mask output (tiles mapped back;
        the larger value where tiles overlap); None when not asked for or not available.
    plan : TilingPlan or None
        The tiling used (:func:`phenofuse.ears.tiling.plan_tiling`): mode, scale, warning.
    """

    boxes: np.ndarray
    tile_index: np.ndarray
    tiles: tuple[Tile, ...]
    tile_counts: tuple[int, ...]
    prob: np.ndarray | None = None
    plan: TilingPlan | None = None


def _paste_prob(full: np.ndarray, tile_prob: np.ndarray, t: Tile) -> None:
    """Put a tile's ear probability (detector pixels) back into the image's (max where set)."""
    if t.canvas is not None:  # drop the padding
        tile_prob = tile_prob[: t.out_height, : t.out_width]
    if tile_prob.shape != (t.height, t.width):
        tile_prob = cv2.resize(tile_prob, (t.width, t.height), interpolation=cv2.INTER_LINEAR)
    region = full[t.y0 : t.y1, t.x0 : t.x1]
    np.maximum(region, tile_prob, out=region)


def detector_input_size(detector: EarDetector, params: EarParams) -> tuple[int, int]:
    """The detector's input ``(width, height)`` in pixels: its own, else ``[ears]
    input_size``, else 1024 x 1024."""
    size = getattr(detector, "input_size", None) or params.input_size or (1024, 1024)
    return int(size[0]), int(size[1])


def detect_ears(
    rgb: np.ndarray,
    detector: EarDetector,
    params: EarParams,
    with_mask: bool = False,
    gsd_mm: float | None = None,
    gsd_basis: str = "stereo",
) -> Detections:
    """Ear boxes of a full image: tiles, detection, mapping back, merging.

    Parameters
    ----------
    rgb : numpy.ndarray
        uint8 H x W x 3 RGB image.
    detector : EarDetector
        The detector (its own thresholds apply to each tile).
    params : EarParams
        Tiling (``tiling``, ``tiling_ground_sampling_mm``, ``tile_grid``, ``tile_resize``,
        ``tile_size``, ``tile_overlap``, ``edge_margin_px``, ``letterbox_value`` for the
        padding) and merging (``merge_method``, ``merge_iou_threshold``,
        ``merge_raw_proposals``, ``max_det`` per tile).
    with_mask : bool
        Also assemble the detector's ear probability (when it has a mask output).
    gsd_mm : float, optional
        Ground sampling at the ear layer (mm per image pixel) for ``tiling = "auto"``
        (:func:`phenofuse.ears.tiling.plan_tiling`); None = ``tiling_ground_sampling_mm``,
        else the image size alone.
    gsd_basis : str
        Where ``gsd_mm`` came from (``stereo``, ``configured``), for the record.

    Returns
    -------
    Detections
    """
    rgb = check_image(rgb)
    h, w = rgb.shape[:2]
    plan = plan_tiling(rgb.shape, params, detector_input_size(detector, params), gsd_mm, gsd_basis)
    tiles = plan.tiles
    grid = plan.mode == "grid"
    with_mask = with_mask and detector.has_mask
    prob = np.zeros((h, w), np.float32) if with_mask else None
    per_tile = []
    for t in tiles:
        img = tile_image(rgb, t, params.letterbox_value)
        if with_mask:
            if params.merge_raw_proposals:
                raw, tile_prob = detector.propose_with_mask(img)
            else:
                raw, tile_prob = detector.predict_with_mask(img)
            if tile_prob is not None:
                _paste_prob(prob, tile_prob, t)
        else:
            raw = detector.propose(img) if params.merge_raw_proposals else detector.predict(img)
        b = tile_to_image(raw, t)
        if plan.mode == "overlap":
            b = drop_edge_boxes(b, t, params.edge_margin_px)
        per_tile.append(b)
    if grid or len(tiles) == 1:
        # Non-overlapping tiles: merging per tile is merging the whole image.
        merged = [merge_boxes(b, w, h, params, params.max_det) for b in per_tile]
        idx = [np.full(len(m), i, np.int64) for i, m in enumerate(merged)]
        boxes = np.concatenate(merged) if merged else empty_boxes()
        tile_index = np.concatenate(idx) if idx else np.zeros(0, np.int64)
        order = np.argsort(-boxes[:, 4], kind="stable")
        boxes, tile_index = boxes[order], tile_index[order]
        counts = tuple(len(m) for m in merged)
    else:
        boxes = merge_boxes(per_tile, w, h, params, params.max_det * len(tiles))
        if params.merge_method == "wbf":
            # Fused clusters of overlapping tiles may still overlap: one NMS pass settles them.
            boxes = nms(boxes, params.merge_iou_threshold)
        tile_index = np.zeros(len(boxes), np.int64)
        counts = (len(boxes),)
    return Detections(boxes, tile_index, tiles, counts, prob, plan)


@dataclass(frozen=True)
class EarResult:
    """Ears of one capture.

    Attributes
    ----------
    boxes : numpy.ndarray
        float64 ``(N, 5)`` ``x0, y0, x1, y1, score`` in image pixels.
    tile_index : numpy.ndarray
        int ``(N,)`` tile of each box.
    mask_reasons : tuple of str
        Per box: ``""`` when its mask was kept, else why it was rejected.
    mask : numpy.ndarray
        bool H x W ear mask.
    labels : numpy.ndarray
        int32 H x W ear objects (0 background, 1..n_objects); ears cut by a junction are one.
    count : int
        Boxes detected (sum of tile detections).
    corrected_count : int
        ``count − (objects in tile masks − objects in the assembled mask)``.
    tile_objects : tuple of int
        Objects in each tile mask.
    n_objects : int
        Objects in the assembled mask.
    density : EarDensity
        Ears per m² (from ``corrected_count``), footprint, distance and its source.
    tiles : tuple of Tile
    qc : tuple of str
        Flags for the capture's qc (default ear distance, guessed bit depth, rejected masks).
    mask_method : str
        How the box masks were made: ``model`` (the detector's ear probability), ``otsu``
        or ``grabcut`` (``segment_method`` ``auto`` resolved).
    tiling : TilingPlan or None
        The tiling used (mode, scale relative to the training scale, warning).
    """

    boxes: np.ndarray
    tile_index: np.ndarray
    mask_reasons: tuple[str, ...]
    mask: np.ndarray
    labels: np.ndarray
    count: int
    corrected_count: int
    tile_objects: tuple[int, ...]
    n_objects: int
    density: EarDensity
    tiles: tuple[Tile, ...] = field(default=())
    qc: tuple[str, ...] = ()
    mask_method: str = "otsu"
    tiling: TilingPlan | None = None

    @property
    def accepted(self) -> np.ndarray:
        """bool ``(N,)``: boxes whose mask was kept."""
        return np.array([r == "" for r in self.mask_reasons], bool)

    @property
    def excess_parts(self) -> int:
        """Ear parts counted twice across junctions."""
        return self.count - self.corrected_count

    def summary(self) -> dict:
        """JSON-able summary (boxes, counts, density, qc; no rasters) for ``ears.json``."""
        d = self.density

        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "boxes": [[float(v) for v in b[:4]] for b in self.boxes],
            "scores": [float(b[4]) for b in self.boxes],
            "mask_rejected": [r for r in self.mask_reasons],
            "count": int(self.count),
            "corrected_count": int(self.corrected_count),
            "tile_objects": [int(v) for v in self.tile_objects],
            "n_objects": int(self.n_objects),
            "ear_density_m2": num(d.density_m2),
            "footprint_m2": num(d.footprint_m2),
            "distance_m": num(d.distance_m),
            "ear_top_depth_m": num(d.ear_top_depth_m),
            "distance_source": d.source,
            "mask_method": self.mask_method,
            "tiling": None if self.tiling is None else self.tiling.summary(),
            "qc": list(self.qc),
        }


def ears_capture(
    rgb: np.ndarray,
    detector: EarDetector,
    params: EarParams,
    depth: np.ndarray | None = None,
    *,
    hfov_deg: float,
    vfov_deg: float,
    bit_depth: int | None = None,
) -> EarResult:
    """Detect, segment, count and convert to density the ears of one RGB capture.

    Parameters
    ----------
    rgb : numpy.ndarray
        H x W x 3 RGB image (uint8, integer at ``bit_depth`` bits, or float in [0, 1]);
        thesis: 2560 x 2048.
    detector : EarDetector
        Ear detector (e.g. from :func:`phenofuse.ears.make_detector`).
    params : EarParams
        Stage parameters.
    depth : numpy.ndarray, optional
        float depth map (m, NaN = no value) in the RGB image's frame, any resolution; None
        when there is no stereo (the configured distance is used and flagged). With
        ``tiling = "auto"`` it also gives the ground sampling at the ear layer
        (:func:`phenofuse.ears.tiling.ear_layer_gsd_mm`) the tiles are chosen from.
    hfov_deg, vfov_deg : float
        Fields of view of the RGB camera (degrees; thesis 44.3 x 33.6).
    bit_depth : int, optional
        Bits per sample of integer ``rgb`` (see :func:`to_uint8`).

    Returns
    -------
    EarResult
    """
    img, qc = to_uint8(rgb, bit_depth)
    if params.segment_method == "model" and not detector.has_mask:
        raise EarModelError(
            "[ears] segment_method = 'model' needs a model with an 'ear_mask' output (the "
            "bundled one has it); set segment_method = 'auto' or 'otsu'",
            getattr(detector, "path", None),
        )
    h, w = img.shape[:2]
    gsd = ear_layer_gsd_mm(depth, w, hfov_deg, params)
    with_mask = params.segment_method in ("auto", "model")
    det = detect_ears(img, detector, params, with_mask=with_mask, gsd_mm=gsd)
    grid = det.plan is not None and det.plan.mode == "grid" and len(det.tiles) > 1
    if grid:
        regions = [
            (det.tiles[i].x0, det.tiles[i].y0, det.tiles[i].x1, det.tiles[i].y1)
            for i in det.tile_index
        ]
    else:
        regions = [(0, 0, w, h)] * len(det.boxes)
    box_masks: list[BoxMask] = segment_boxes(img, det.boxes, params, regions, det.prob)
    asm: AssembledMask = assemble_masks(
        img.shape,
        box_masks,
        det.tile_index,
        det.tiles,
        params.junction_fill_px,
        params.connectivity,
        junctions=grid,
    )
    count = len(det.boxes)
    corrected = max(0, count - asm.excess_parts)
    dens = ear_density(corrected, asm.mask, params, depth, hfov_deg=hfov_deg, vfov_deg=vfov_deg)
    reasons = tuple(bm.reason for bm in box_masks)
    mask_method = "model" if det.prob is not None else params.segment_method
    mask_method = "otsu" if mask_method == "auto" else mask_method
    n_rej = sum(1 for r in reasons if r)
    flags = qc + dens.qc + ((f"ear_masks_rejected:{n_rej}",) if n_rej else ())
    if det.plan is not None and det.plan.warning:
        plan = det.plan
        flags += (f"ear_tiling_misscaled:{plan.requested}:{plan.relative_scale:.2f}:{plan.basis}",)
    return EarResult(
        boxes=det.boxes,
        tile_index=det.tile_index,
        mask_reasons=reasons,
        mask=asm.mask,
        labels=asm.labels,
        count=count,
        corrected_count=corrected,
        tile_objects=asm.tile_objects,
        n_objects=asm.n_objects,
        density=dens,
        tiles=det.tiles,
        qc=flags,
        mask_method=mask_method,
        tiling=det.plan,
    )
