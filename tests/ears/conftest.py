"""Fixtures of the ear tests: tiny ONNX graphs built with onnx.helper, a blob detector."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from phenofuse.ears import EarDetector, EarParams


def _model(nodes, inits, size, dynamic, out_shape, path: Path, extra_outputs=()) -> Path:
    h, w = ("h", "w") if dynamic else (size[1], size[0])
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, out_shape)
    extra = [helper.make_tensor_value_info(n, TensorProto.FLOAT, sh) for n, sh in extra_outputs]
    graph = helper.make_graph(nodes, "tiny_yolo", [inp], [out, *extra], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def constant_model(path: Path, output: np.ndarray, size=(1024, 1024), dynamic=False) -> Path:
    """A graph whose output is ``output`` (+ 0 x the input mean, so the input is used)."""
    const = numpy_helper.from_array(np.asarray(output, np.float32), "const")
    zero = numpy_helper.from_array(np.zeros((), np.float32), "zero")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Add", ["const", "m0"], ["output0"]),
    ]
    return _model(nodes, [const, zero], size, dynamic, list(output.shape), path)


def red_mask_model(path: Path, output: np.ndarray, size=(1024, 1024)) -> Path:
    """:func:`constant_model` plus an ``ear_mask`` output: the red channel averaged over
    4 x 4 cells, ``(1, 1, H/4, W/4)`` (EarNet's mask layout)."""
    inits = [
        numpy_helper.from_array(np.asarray(output, np.float32), "const"),
        numpy_helper.from_array(np.zeros((), np.float32), "zero"),
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([1], np.int64), "s1"),
        numpy_helper.from_array(np.array([1], np.int64), "ax"),
    ]
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Add", ["const", "m0"], ["output0"]),
        helper.make_node("Slice", ["images", "s0", "s1", "ax"], ["red"]),
        helper.make_node("AveragePool", ["red"], ["ear_mask"], kernel_shape=[4, 4], strides=[4, 4]),
    ]
    mask_shape = [1, 1, size[1] // 4, size[0] // 4]
    return _model(nodes, inits, size, False, list(output.shape), path, [("ear_mask", mask_shape)])


def mean_red_model(path: Path, box_xywh, size=(1024, 1024), dynamic=False) -> Path:
    """A YOLOv5-style graph with one box whose objectness is the mean of input channel 0.

    Output (1, 1, 6) = cx, cy, w, h, mean(images[:, 0]), 1.
    """
    inits = [
        numpy_helper.from_array(np.array([0], np.int64), "s0"),
        numpy_helper.from_array(np.array([1], np.int64), "s1"),
        numpy_helper.from_array(np.array([1], np.int64), "ax"),
        numpy_helper.from_array(np.array([1, 1, 1], np.int64), "shape"),
        numpy_helper.from_array(np.asarray(box_xywh, np.float32).reshape(1, 1, 4), "xywh"),
        numpy_helper.from_array(np.ones((1, 1, 1), np.float32), "cls"),
    ]
    nodes = [
        helper.make_node("Slice", ["images", "s0", "s1", "ax"], ["red"]),
        helper.make_node("ReduceMean", ["red"], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m", "shape"], ["obj"]),
        helper.make_node("Concat", ["xywh", "obj", "cls"], ["output0"], axis=2),
    ]
    return _model(nodes, inits, size, dynamic, [1, 1, 6], path)


class BlobDetector(EarDetector):
    """Test detector: boxes around connected blobs whose red channel exceeds 127.

    Scores are 0.9; boxes are the blobs' pixel extents (corners at pixel edges).
    """

    name = "test_blob"

    def propose(self, image: np.ndarray) -> np.ndarray:
        fg = (image[..., 0] > 127).astype(np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        rows = [[x, y, x + w, y + h, 0.9] for x, y, w, h, a in stats[1:] if a >= 4]
        return np.asarray(rows, np.float64).reshape(-1, 5)


@pytest.fixture
def onnx_graphs():
    """Builders of tiny ONNX models: ``constant``, ``mean_red``, ``red_mask``."""
    return {"constant": constant_model, "mean_red": mean_red_model, "red_mask": red_mask_model}


@pytest.fixture
def blob_detector():
    """Factory ``blob_detector(params=None)`` of the test blob detector."""
    return lambda params=None: BlobDetector(params or EarParams())
