"""Wheat-ear detection, segmentation, counting and density (docs/methods/ears.md, thesis Ch. V).

- :class:`EarDetector` interface, adapter registry (:func:`register_detector`,
  :func:`make_detector`, :func:`available_detectors`) and the ONNX YOLO adapter
  (:class:`YoloOnnxDetector`, YOLOv5 / YOLOv8 / YOLO11 exports on onnxruntime's CPU provider);
- tiling of a capture (thesis 2 x 2 quarters resized to 1024 x 1024, or overlapping tiles),
  merging by weighted boxes fusion or NMS (:func:`detect_ears`);
- class-agnostic masks inside the boxes with a rejection rule (:func:`segment_box`), tile
  masks assembled with the junction fill, the junction-corrected count, ears per m² (Eq. 9)
  (:func:`ears_capture`);
- metrics (:mod:`phenofuse.ears.metrics`) and label readers (:mod:`phenofuse.ears.datasets`);
  file-level entry points for the CLI (:func:`detect_images`, :func:`evaluate_folder`).
"""

from phenofuse.ears.batch import detect_images, evaluate_folder, read_rgb
from phenofuse.ears.count import Detections, EarResult, detect_ears, ears_capture, to_uint8
from phenofuse.ears.density import EarDensity, ear_density, ear_top_depth, footprint_m2
from phenofuse.ears.detector import (
    EarDetector,
    EarImageError,
    EarModelError,
    available_detectors,
    make_detector,
    register_detector,
)
from phenofuse.ears.masks import AssembledMask, assemble_masks, fill_junction
from phenofuse.ears.merge import merge_boxes, nms, wbf
from phenofuse.ears.onnx_yolo import YoloOnnxDetector, decode_yolo_output, letterbox
from phenofuse.ears.segment import BoxMask, MaskQuality, segment_box, segment_boxes
from phenofuse.ears.tiling import Tile, make_tiles
from phenofuse.params.ears import EarParams

__all__ = [
    "AssembledMask",
    "BoxMask",
    "Detections",
    "EarDensity",
    "EarDetector",
    "EarImageError",
    "EarModelError",
    "EarParams",
    "EarResult",
    "MaskQuality",
    "Tile",
    "YoloOnnxDetector",
    "assemble_masks",
    "available_detectors",
    "decode_yolo_output",
    "detect_ears",
    "detect_images",
    "ear_density",
    "ear_top_depth",
    "ears_capture",
    "evaluate_folder",
    "fill_junction",
    "footprint_m2",
    "letterbox",
    "make_detector",
    "make_tiles",
    "merge_boxes",
    "nms",
    "read_rgb",
    "register_detector",
    "segment_box",
    "segment_boxes",
    "to_uint8",
    "wbf",
]
