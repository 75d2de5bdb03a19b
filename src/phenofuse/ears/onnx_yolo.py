"""Adapter for a YOLO-family ear model exported to ONNX, run by onnxruntime (CPU).

A lab that trained YOLOv5, YOLOv8 or YOLO11 elsewhere exports it (``export.py --include
onnx`` or ``yolo export format=onnx``) and names the file in ``[ears] model_path``. The
adapter

1. letterboxes the RGB image into the network input (aspect kept, grey padding, YOLO's
   rounding), scales it to [0, 1] float, CHW, batch 1;
2. decodes the first output: YOLOv5 ``(1, N, 5 + nc)`` = ``cx, cy, w, h, objectness,
   class scores`` (score = objectness x best class score); YOLOv8/11 ``(1, 4 + nc, N)`` =
   ``cx, cy, w, h, class scores`` (score = best class score); or an end-to-end export
   ``(1, N, 6)`` = ``x0, y0, x1, y1, score, class`` (NMS inside the graph);
3. keeps the boxes scoring at least ``conf_threshold`` (``max_candidates`` best), maps them
   back through the letterbox to image pixels; :meth:`~EarDetector.predict` then applies NMS
   at ``iou_threshold`` and keeps ``max_det`` boxes;
4. when the graph has an output named ``ear_mask`` (the bundled EarNet: ``(1, 1, h, w)`` ear
   probability on a coarser grid of the network input), maps it back through the letterbox
   to an H x W probability of the image (bilinear).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenofuse.ears.detector import (
    EarDetector,
    EarModelError,
    check_image,
    empty_boxes,
    register_detector,
)
from phenofuse.ears.merge import clean_boxes, sort_boxes
from phenofuse.params.ears import EarParams, resolve_model_path

__all__ = ["MASK_OUTPUT", "Letterbox", "YoloOnnxDetector", "decode_yolo_output", "letterbox"]

MASK_OUTPUT = "ear_mask"
"""Name of the optional ONNX output holding the ear probability ``(1, 1, h, w)``."""

DEFAULT_INPUT = 1024
DEFAULT_CONF = 0.25
"""Confidence threshold of a model whose ONNX metadata names none (YOLO's default)."""


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input.

    Attributes
    ----------
    scale_x, scale_y : float
        Resized size / original size along x and y (equal up to rounding).
    pad_left, pad_top : int
        Padding added on the left and top, in network pixels.
    width, height : int
        Original image size in pixels.
    """

    scale_x: float
    scale_y: float
    pad_left: int
    pad_top: int
    width: int
    height: int

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        """Map ``(N, >=4)`` boxes from network pixels back to image pixels (copy)."""
        out = np.array(boxes, np.float64, copy=True).reshape(len(boxes), -1)
        out[:, [0, 2]] = (out[:, [0, 2]] - self.pad_left) / self.scale_x
        out[:, [1, 3]] = (out[:, [1, 3]] - self.pad_top) / self.scale_y
        return out


def letterbox(
    image: np.ndarray, size: tuple[int, int], value: int = 114
) -> tuple[np.ndarray, Letterbox]:
    """Fit an image into ``size`` keeping its aspect ratio (YOLOv5 / Ultralytics letterbox).

    Parameters
    ----------
    image : numpy.ndarray
        H x W x C uint8.
    size : tuple of int
        Network input ``(width, height)`` in pixels.
    value : int
        Grey level of the padding.

    Returns
    -------
    padded : numpy.ndarray
        ``height x width x C`` uint8.
    box : Letterbox
        The mapping, for :meth:`Letterbox.to_image`.
    """
    h, w = image.shape[:2]
    out_w, out_h = int(size[0]), int(size[1])
    r = min(out_w / w, out_h / h)
    new_w, new_h = round(w * r), round(h * r)
    if (new_w, new_h) != (w, h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    dw, dh = (out_w - new_w) / 2.0, (out_h - new_h) / 2.0
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    bottom += out_h - (new_h + top + bottom)
    right += out_w - (new_w + left + right)
    if top or bottom or left or right:
        image = cv2.copyMakeBorder(
            image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(value,) * 3
        )
    return image, Letterbox(new_w / w, new_h / h, int(left), int(top), w, h)


def _xywh_to_xyxy(xywh: np.ndarray) -> np.ndarray:
    cx, cy, bw, bh = xywh.T
    return np.column_stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])


def decode_yolo_output(
    output: np.ndarray,
    output_format: str = "auto",
    conf_threshold: float = 0.25,
    class_ids: list[int] | None = None,
    max_candidates: int = 30000,
) -> np.ndarray:
    """Boxes and scores from a YOLO network output, in network input pixels.

    Parameters
    ----------
    output : numpy.ndarray
        First network output: ``(1, N, 5 + nc)`` (yolov5), ``(1, 4 + nc, N)`` (yolov8) or
        ``(1, N, 6)`` (end2end); the batch axis may be absent.
    output_format : {"auto", "yolov5", "yolov8", "end2end"}
        ``auto``: yolov8 when the second-last axis is the shorter (channels first) and
        holds at least 5 entries, else yolov5.
    conf_threshold : float
        Lowest kept score.
    class_ids : list of int, optional
        Classes counted as ears; None = every class.
    max_candidates : int
        Most boxes kept (highest scores).

    Returns
    -------
    numpy.ndarray
        float64 ``(M, 5)`` ``x0, y0, x1, y1, score`` by descending score.

    Raises
    ------
    ValueError
        An output whose shape does not fit the format.
    """
    out = np.asarray(output)
    if out.ndim == 3:
        if out.shape[0] != 1:
            raise ValueError(f"expected batch size 1, got output shape {out.shape}")
        out = out[0]
    if out.ndim != 2:
        raise ValueError(f"expected a (1, N, C) or (1, C, N) output, got shape {output.shape}")
    out = out.astype(np.float64)
    fmt = output_format
    if fmt == "auto":
        # channels are the shorter axis; a channel axis needs >= 5 entries (4 + 1 class)
        fmt = "yolov8" if 5 <= out.shape[0] < out.shape[1] else "yolov5"
    if fmt == "yolov8":
        out = out.T
    n_cols = out.shape[1]
    if fmt == "end2end":
        if n_cols < 5:
            raise ValueError(f"end2end output needs >= 5 columns, got shape {output.shape}")
        boxes = out[:, :4]
        scores = out[:, 4]
        if class_ids is not None and n_cols >= 6:
            keep = np.isin(out[:, 5].round().astype(np.int64), class_ids)
            boxes, scores = boxes[keep], scores[keep]
    else:
        first_cls = 5 if fmt == "yolov5" else 4
        if n_cols < first_cls + (0 if fmt == "yolov5" else 1):
            raise ValueError(f"{fmt} output has too few columns: shape {output.shape}")
        cls = out[:, first_cls:]
        if class_ids is not None:
            if cls.shape[1] == 0 or max(class_ids) >= cls.shape[1] or min(class_ids) < 0:
                raise ValueError(f"class_ids {class_ids} outside the model's {cls.shape[1]}")
            cls = cls[:, class_ids]
        best = cls.max(axis=1) if cls.shape[1] else np.ones(len(out))
        scores = best * out[:, 4] if fmt == "yolov5" else best
        boxes = _xywh_to_xyxy(out[:, :4])
    keep = np.isfinite(scores) & (scores >= conf_threshold)
    res = np.column_stack([boxes[keep], scores[keep]])
    return sort_boxes(res)[:max_candidates]


@register_detector("yolo_onnx")
class YoloOnnxDetector(EarDetector):
    """A YOLOv5 / YOLOv8 / YOLO11 ear model exported to ONNX, on onnxruntime's CPU provider.

    Parameters
    ----------
    params : EarParams
        ``model_path`` (the ``.onnx`` file), ``output_format``, ``input_size`` (for dynamic
        inputs), ``class_ids``, ``conf_threshold``, ``iou_threshold``, ``max_candidates``,
        ``max_det``, ``letterbox_value``, ``threads``.

    Raises
    ------
    EarModelError
        No model configured, a missing file, a file onnxruntime cannot load, or a graph
        whose input is not an image batch ``(1, 3, H, W)``; the message names the file.
    """

    def __init__(self, params: EarParams | None = None):
        super().__init__(params)
        import onnxruntime as ort

        path = resolve_model_path(self.params.model_path)
        if path is None:
            raise EarModelError("no ear model configured ([ears] model_path)")
        self.path = path
        if not self.path.is_file():
            raise EarModelError("ear model file not found", self.path)
        opts = ort.SessionOptions()
        if self.params.threads:
            opts.intra_op_num_threads = self.params.threads
            opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises several private exception types
            raise EarModelError(f"does not load as an ONNX model ({exc})", self.path) from exc
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            shapes = [i.shape for i in inputs]
            raise EarModelError(f"expected one (1, 3, H, W) input, got {shapes}", self.path)
        inp = inputs[0]
        if isinstance(inp.shape[1], int) and inp.shape[1] != 3:
            raise EarModelError(f"expected 3 input channels, got shape {inp.shape}", self.path)
        if inp.type not in ("tensor(float)", "tensor(float16)"):
            raise EarModelError(f"expected a float input, got {inp.type}", self.path)
        self.input_name = inp.name
        self.input_dtype = np.float16 if inp.type == "tensor(float16)" else np.float32
        h, w = inp.shape[2], inp.shape[3]
        if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
            self.input_size = (w, h)
        elif self.params.input_size is not None:
            self.input_size = (self.params.input_size[0], self.params.input_size[1])
        else:
            self.input_size = (DEFAULT_INPUT, DEFAULT_INPUT)
        outputs = [o.name for o in self.session.get_outputs()]
        self.output_name = outputs[0]
        self.mask_name = MASK_OUTPUT if MASK_OUTPUT in outputs[1:] else None
        self.has_mask = self.mask_name is not None
        meta = self.session.get_modelmeta().custom_metadata_map
        if self.params.conf_threshold is not None:
            self.conf_threshold = float(self.params.conf_threshold)
        else:
            try:
                self.conf_threshold = float(meta.get("conf_threshold", DEFAULT_CONF))
            except ValueError as exc:
                raise EarModelError(
                    f"metadata conf_threshold={meta['conf_threshold']!r} is not a number",
                    self.path,
                ) from exc

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, Letterbox]:
        """Letterboxed, [0, 1]-scaled ``(1, 3, H, W)`` tensor of an RGB image, and the mapping."""
        padded, box = letterbox(check_image(image), self.input_size, self.params.letterbox_value)
        x = padded.transpose(2, 0, 1)[None].astype(self.input_dtype) / self.input_dtype(255)
        return np.ascontiguousarray(x), box

    def propose(self, image: np.ndarray) -> np.ndarray:
        """Box candidates above ``conf_threshold`` in image pixels (see :class:`EarDetector`)."""
        return self._run(image, with_mask=False)[0]

    def propose_with_mask(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Box candidates and the H x W float32 ear probability (None without ``ear_mask``)."""
        return self._run(image, with_mask=self.has_mask)

    def _mask_to_image(self, prob: np.ndarray, box: Letterbox) -> np.ndarray:
        p = np.asarray(prob, np.float32)
        if p.ndim != 4 or p.shape[:2] != (1, 1):
            raise ValueError(f"{MASK_OUTPUT} output must be (1, 1, h, w), got shape {p.shape}")
        net_w, net_h = self.input_size
        full = cv2.resize(p[0, 0], (net_w, net_h), interpolation=cv2.INTER_LINEAR)
        x0, y0 = box.pad_left, box.pad_top
        x1, y1 = x0 + round(box.width * box.scale_x), y0 + round(box.height * box.scale_y)
        inner = full[y0:y1, x0:x1]
        if inner.shape[:2] != (box.height, box.width):
            inner = cv2.resize(inner, (box.width, box.height), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(inner, np.float32)

    def _run(self, image: np.ndarray, with_mask: bool) -> tuple[np.ndarray, np.ndarray | None]:
        x, box = self.preprocess(image)
        names = [self.output_name] + ([self.mask_name] if with_mask else [])
        prob = None
        try:
            res = self.session.run(names, {self.input_name: x})
            out = res[0]
            if with_mask:
                prob = self._mask_to_image(res[1], box)
            dec = decode_yolo_output(
                out,
                self.params.output_format,
                self.conf_threshold,
                self.params.class_ids,
                self.params.max_candidates,
            )
        except ValueError as exc:
            raise EarModelError(str(exc), self.path) from exc
        except Exception as exc:  # onnxruntime run failures
            raise EarModelError(f"inference failed ({exc})", self.path) from exc
        if len(dec) == 0:
            return empty_boxes(), prob
        mapped = box.to_image(dec)
        return sort_boxes(clean_boxes(mapped, box.width, box.height)), prob
