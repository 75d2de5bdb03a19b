"""Parameters of the ear stage (``[ears]`` table, docs/methods/ears.md, thesis Ch. V).

Defaults follow the thesis except for the tiling: a YOLO-family detector fed with tiles
chosen so that ears reach it at the scale it was trained at (``tiling = "auto"``; the thesis'
four 1280 x 1024 quarters of a 2560 x 2048 image resized to 1024 x 1024 are ``"grid"``); box
proposals merged across tiles; a class-agnostic mask inside each box with a rejection rule for
masks that are not an ear (thesis Fig. 20); tile masks joined across a junction when two ear
pixels on either side lie within 10 px; the count corrected for ears cut by a junction; ears
per m² from the image footprint at the median ear depth + 0.05 m (Eq. 9).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import model_validator

from phenofuse.params.base import Section, field

BUNDLED_MODEL = Path(__file__).resolve().parents[1] / "ears" / "models" / "earnet.onnx"
"""The ear detector shipped with phenofuse (``[ears] model_path = "bundled"``)."""


def resolve_model_path(value: str | None) -> Path | None:
    """The model file named by ``[ears] model_path``: None for no model, the bundled file
    for ``"bundled"``, else the path as given."""
    if value is None or str(value).strip().lower() in ("", "none"):
        return None
    if str(value).strip().lower() == "bundled":
        return BUNDLED_MODEL
    return Path(value)


class EarParams(Section):
    """Ear detection, segmentation, counting and density of one RGB capture."""

    # Detector ---------------------------------------------------------------------------
    adapter: str = field(
        "yolo_onnx",
        description="Detector adapter name from the registry (phenofuse.ears.available_detectors)",
    )
    model_path: str | None = field(
        "bundled",
        description="Model file of the detector (an ONNX export of a YOLO-family model); "
        "'bundled' = the EarNet model shipped with phenofuse (docs/models/ears.md); "
        "'none' or empty = no ear model (the ear step is skipped with a qc reason)",
    )
    output_format: Literal["auto", "yolov5", "yolov8", "end2end"] = field(
        "auto",
        description="Layout of the model output: yolov5 (1, N, 5+nc) with objectness, yolov8 "
        "(1, 4+nc, N) without (YOLOv8/11), end2end (1, N, 6) x0 y0 x1 y1 score class after "
        "NMS in the graph; auto picks yolov5 or yolov8 from the shape",
    )
    input_size: list[int] | None = field(
        None,
        description="Network input [width, height] when the ONNX input has dynamic axes; "
        "None = read it from the model (1024 x 1024 when dynamic)",
        unit="px",
        min_length=2,
        max_length=2,
    )
    class_ids: list[int] | None = field(
        None,
        description="Model classes that are ears (score = best of these); None = all classes",
    )
    letterbox_value: int = field(
        114,
        description="Grey level of the letterbox padding (YOLO convention)",
        ge=0,
        le=255,
    )
    conf_threshold: float | None = field(
        None,
        description="Keep boxes whose confidence (objectness x class score for yolov5) is at "
        "least this; None = the model's own value (ONNX metadata 'conf_threshold': 0.4 for "
        "the bundled model, chosen on its validation sets), else 0.25",
        ge=0,
        le=1,
    )
    iou_threshold: float = field(
        0.45,
        description="IoU above which the detector's own NMS drops the lower-scoring box",
        gt=0,
        le=1,
    )
    max_candidates: int = field(
        30000,
        description="Most box proposals per tile kept (highest scores) before NMS / fusion",
        ge=1,
    )
    max_det: int = field(
        1000,
        description="Most ears kept per detector call, i.e. per tile (dense canopies hold "
        "several hundred ears per capture)",
        ge=1,
    )
    threads: int = field(
        0,
        description="onnxruntime intra-op threads; 0 = onnxruntime's default (all cores)",
        ge=0,
    )

    # Tiling -----------------------------------------------------------------------------
    tiling: Literal["auto", "grid", "overlap", "none"] = field(
        "auto",
        description="auto = tiles chosen from the image size and, when known, the ground "
        "sampling (stereo depth or tiling_ground_sampling_mm) so that ears reach the detector "
        "at the scale it was trained at (docs/methods/ears.md#tiling); grid = the thesis' "
        "non-overlapping tiles (2 x 2 quarters of 2560 x 2048), each resized to tile_resize; "
        "overlap = tiles of tile_size with overlap; none = the whole image at once. A forced "
        "mode that rescales ears far from the training scale is flagged "
        "(qc ear_tiling_misscaled)",
    )
    tiling_ground_sampling_mm: float | None = field(
        None,
        description="tiling = 'auto': the RGB image's ground sampling at the ear layer (mm "
        "per image pixel) when there is no stereo depth, e.g. the rig's nominal value; None "
        "= from the stereo depth, else the image size alone (its pixels taken to be at the "
        "training scale, as GWHD's are)",
        unit="mm",
        gt=0,
    )
    tiling_max_enlargement: float = field(
        2.0,
        description="tiling = 'auto': the most the training scale may ask an image to be "
        "enlarged (detector px per image px). Past about 2x, leaf texture turns into ear-like "
        "blobs: the half-size demo's ear-free BBCH 32 captures, whose canopy top lies far "
        "from the camera, got 71-101 false ears at 2.7x against 2-8 at the grid's 1.6-2.0x",
        gt=0,
    )
    tile_grid: list[int] = field(
        default_factory=lambda: [2, 2],
        description="Grid mode: tiles across [columns, rows]",
        min_length=2,
        max_length=2,
    )
    tile_resize: list[int] | None = field(
        default_factory=lambda: [1024, 1024],
        description="Each tile (grid and overlap modes) is resized to [width, height] before "
        "detection (thesis: 1280 x 1024 -> 1024 x 1024 so ears match GWHD scale); None = "
        "native size",
        unit="px",
        min_length=2,
        max_length=2,
    )
    tile_size: list[int] = field(
        default_factory=lambda: [1280, 1024],
        description="Overlap mode: tile [width, height] in image pixels",
        unit="px",
        min_length=2,
        max_length=2,
    )
    tile_overlap: float = field(
        0.2,
        description="Overlap mode: share of the tile size shared with the neighbour tile; "
        "auto mode: the least share (should exceed the largest ear)",
        ge=0,
        lt=1,
    )
    edge_margin_px: float = field(
        2.0,
        description="Overlap mode: boxes touching an inner tile edge within this margin are "
        "dropped (the ear is seen whole by the neighbour tile)",
        unit="px",
        ge=0,
    )

    # Merging ----------------------------------------------------------------------------
    merge_method: Literal["wbf", "nms"] = field(
        "nms",
        description="How the tiles' box proposals become final boxes: weighted boxes fusion "
        "(thesis, ensemble_boxes) or NMS; default from benchmarks/ears.py (WBF on a single "
        "model can lose to NMS, ensemble-boxes issue #17)",
    )
    merge_iou_threshold: float = field(
        0.45,
        description="IoU above which two proposals are the same ear when merging (NMS "
        "threshold or WBF iou_thr); 0.45 gave the best F1 for both in benchmarks/ears.py",
        gt=0,
        le=1,
    )
    merge_raw_proposals: bool = field(
        True,
        description="Merge the detector's raw proposals (before its own NMS, as in the thesis "
        "where WBF replaced NMS); False = merge the detector's final boxes",
    )
    wbf_conf_type: Literal["avg", "max", "box_and_model_avg", "absent_model_aware_avg"] = field(
        "avg", description="ensemble_boxes WBF confidence of a fused box"
    )

    # Segmentation -----------------------------------------------------------------------
    segment_method: Literal["auto", "model", "otsu", "grabcut"] = field(
        "auto",
        description="Mask inside each box: 'model' = the detector's ear-probability output "
        "(the bundled EarNet has one, trained on simulated ear masks) >= mask_threshold; "
        "'otsu' = class-agnostic Otsu on segment_channel; 'grabcut' = GrabCut (colour "
        "models, box as initial foreground); 'auto' = 'model' when the detector has a mask "
        "output, else 'otsu'. Pixel mask F1 on held-out simulated captures: "
        "docs/models/ears.md",
    )
    mask_threshold: float = field(
        0.25,
        description="Ear probability at or above which a pixel of a box belongs to its ear "
        "(segment_method 'model'). Chosen on the validation tiles (v5_sim_val + "
        "v5_sim_tex_val, pixel mask F1): 0.15 / 0.25 / 0.5 give 0.67 / 0.68 / 0.64 with the "
        "shape rules, 0.71 at 0.25 without them",
        gt=0,
        lt=1,
    )
    segment_channel: Literal["lab_l", "lab_b", "gray", "exg_inv"] = field(
        "lab_l",
        description="Otsu channel: CIELAB lightness, CIELAB b (yellowness), grey, or "
        "-(2g - r - b) (ears less green than leaves); the ear is the side holding the box "
        "centre",
    )
    grabcut_iterations: int = field(2, description="GrabCut iterations", ge=1)
    grabcut_max_side: int = field(
        64,
        description="GrabCut runs on the box's context shrunk so its longer side is at most "
        "this (speed); the mask is scaled back",
        unit="px",
        ge=8,
    )
    grabcut_margin: float = field(
        0.25,
        description="Context around the box given to GrabCut as background, as a share of "
        "the box size (clipped to the tile); other detected boxes in it are probable "
        "foreground, so neighbouring ears do not teach the background model ear colours",
        ge=0,
    )
    keep_largest_component: bool = field(
        True,
        description="Keep only the largest connected part of a box's Otsu or GrabCut mask "
        "(one ear); the model's masks keep every part",
    )
    connectivity: Literal[1, 2] = field(
        2, description="Pixel connectivity of ear objects: 1 = 4-neighbours, 2 = 8-neighbours"
    )

    # Mask rejection (thesis Fig. 20: the mask picks a leaf) -----------------------------
    min_fill: float = field(
        0.15, description="Reject masks covering less than this share of their box", ge=0, le=1
    )
    max_fill: float = field(
        0.92,
        description="Reject masks covering more than this share of their box (no contrast: "
        "the whole box came out)",
        ge=0,
        le=1,
    )
    min_thickness: float = field(
        0.2,
        description="Reject masks thinner than this: minor axis of the mask's ellipse / "
        "shorter box side (a leaf strip crossing the box)",
        ge=0,
    )
    max_border_fraction: float = field(
        0.5,
        description="Reject masks covering more than this share of the box perimeter (the "
        "mask runs out of the box on all sides: background, not an ear)",
        ge=0,
        le=1,
    )
    max_centroid_offset: float = field(
        0.4,
        description="Reject masks whose centroid lies farther from the box centre than this "
        "share of the half-diagonal (the mask picked something beside the ear)",
        ge=0,
    )

    # Tile masks and count -----------------------------------------------------------------
    junction_fill_px: int = field(
        10,
        description="Across a tile junction, pixels between two ear pixels on either side at "
        "most this far apart join the mask (thesis: 10 px)",
        unit="px",
        ge=0,
    )

    max_ground_sampling_mm: float | None = field(
        1.0,
        description="Coarsest RGB ground sampling (mm per image pixel at the canopy distance) "
        "the detector runs on; coarser captures are not detected on (qc "
        "ear_resolution_too_low) because upsampled ears a few pixels wide are not what the "
        "model learned (the bundled model: 0.3-0.6 mm, docs/models/ears.md). None = no limit",
        unit="mm",
        gt=0,
    )

    # Density (Eq. 9) ----------------------------------------------------------------------
    ear_depth_offset_m: float = field(
        0.05,
        description="Added to the median ear-top depth to reach mid-ear (Eq. 9)",
        unit="m",
    )
    default_ear_distance_m: float = field(
        1.5,
        description="Camera to ear-top distance used when stereo depth is missing or has too "
        "few ear pixels (flagged in qc)",
        unit="m",
        gt=0,
    )
    min_depth_pixels: int = field(
        50,
        description="Fewest valid ear-pixel depths for the stereo distance",
        unit="px",
        ge=1,
    )
    depth_range_m: list[float] = field(
        default_factory=lambda: [0.3, 5.0],
        description="Ear depths outside [min, max] are ignored as stereo outliers",
        unit="m",
        min_length=2,
        max_length=2,
    )

    @model_validator(mode="after")
    def _check(self) -> EarParams:
        if self.min_fill > self.max_fill:
            raise ValueError(f"min_fill {self.min_fill} > max_fill {self.max_fill}")
        if self.depth_range_m[0] >= self.depth_range_m[1]:
            raise ValueError(f"depth_range_m {self.depth_range_m} must be increasing")
        if min(self.tile_grid) < 1 or min(self.tile_size) < 1:
            raise ValueError("tile_grid and tile_size must be positive")
        if self.tile_resize is not None and min(self.tile_resize) < 1:
            raise ValueError("tile_resize must be positive")
        if self.input_size is not None and min(self.input_size) < 1:
            raise ValueError("input_size must be positive")
        return self
