"""The ONNX YOLO adapter on tiny graphs built with onnx.helper: output decoding (YOLOv5,
YOLOv8, end-to-end), letterbox inverse mapping, thresholds, NMS, max_det, model errors."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.ears import (
    EarModelError,
    EarParams,
    YoloOnnxDetector,
    available_detectors,
    decode_yolo_output,
    letterbox,
    make_detector,
)

# float32 graph outputs and the letterbox scale 0.5 / 1.25 are exact in binary: 1e-9 px.
TOL = 1e-9


def v5_rows():
    """YOLOv5 rows cx, cy, w, h, obj, cls0, cls1 in network pixels, and expected scores."""
    rows = np.array(
        [
            [512, 512, 100, 50, 0.9, 0.9, 0.1],  # score 0.81
            [520, 512, 100, 50, 0.8, 0.9, 0.1],  # 0.72, IoU 0.85 with row 0: NMS drops it
            [200, 400, 40, 80, 0.5, 0.6, 0.2],  # 0.30
            [800, 600, 60, 60, 0.6, 0.4, 0.0],  # 0.24 < 0.25: dropped
            [300, 700, 50, 50, 0.95, 0.1, 0.9],  # class 1 only: 0.855 (0.095 for class 0)
        ],
        np.float32,
    )
    return rows


def v5_output(rows: np.ndarray, n_anchor: int = 300) -> np.ndarray:
    """(1, N, 5 + nc) output: the rows then zero-score anchors, like a real export's N."""
    return np.concatenate([rows, np.zeros((n_anchor, rows.shape[1]), np.float32)])[None]


def test_registry_and_missing_model():
    assert "yolo_onnx" in available_detectors()
    with pytest.raises(EarModelError, match="no ear model configured"):
        make_detector(EarParams(model_path="none"))
    with pytest.raises(EarModelError, match="unknown ear detector adapter"):
        make_detector(EarParams(adapter="nope", model_path="x.onnx"))


def test_model_that_does_not_load_names_the_file(tmp_path):
    bad = tmp_path / "garbage.onnx"
    bad.write_bytes(b"not a protobuf at all")
    with pytest.raises(EarModelError) as err:
        make_detector(EarParams(model_path=str(bad)))
    assert str(bad) in str(err.value) and err.value.path == str(bad)
    missing = tmp_path / "missing.onnx"
    with pytest.raises(EarModelError, match="not found") as err:
        make_detector(EarParams(model_path=str(missing)))
    assert str(missing) in str(err.value)


def test_letterbox_geometry():
    img = np.zeros((1024, 2048, 3), np.uint8)
    out, lb = letterbox(img, (1024, 1024), 114)
    assert out.shape == (1024, 1024, 3)
    assert (lb.scale_x, lb.scale_y, lb.pad_left, lb.pad_top) == (0.5, 0.5, 0, 256)
    assert (out[:256] == 114).all() and (out[256:768] == 0).all() and (out[768:] == 114).all()
    # odd padding: YOLO's round(d -/+ 0.1) puts the extra pixel at the bottom / right
    out, lb = letterbox(np.zeros((101, 200, 3), np.uint8), (64, 64))
    assert out.shape == (64, 64, 3) and lb.pad_top == round((64 - 32) / 2 - 0.1)


def test_yolov5_decoding_letterbox_thresholds_nms(tmp_path, onnx_graphs):
    rows = v5_rows()
    path = onnx_graphs["constant"](tmp_path / "v5.onnx", v5_output(rows))
    det = YoloOnnxDetector(EarParams(model_path=str(path)))
    assert det.input_size == (1024, 1024)
    image = np.zeros((1024, 2048, 3), np.uint8)  # letterbox: scale 0.5, pad top 256
    got = det.propose(image)

    def to_img(r):
        cx, cy, w, h = r[:4].astype(np.float64)
        return [
            (cx - w / 2) / 0.5,
            (cy - h / 2 - 256) / 0.5,
            (cx + w / 2) / 0.5,
            (cy + h / 2 - 256) / 0.5,
        ]

    scores = rows[:, 4].astype(np.float64) * rows[:, 5:].astype(np.float64).max(axis=1)
    keep = np.nonzero(scores >= 0.25)[0]
    keep = keep[np.argsort(-scores[keep])]
    want = np.array([to_img(rows[i]) + [scores[i]] for i in keep])
    np.testing.assert_allclose(got, want, atol=1e-6)  # float32 products of the scores
    assert len(got) == 4  # the 0.24 box is below conf_threshold
    final = det.predict(image)
    assert len(final) == 3  # the IoU-0.85 duplicate is suppressed
    np.testing.assert_allclose(final[:, :4], want[[0, 1, 3], :4], atol=TOL)
    # class filter: only class 0 counts as ears
    det0 = YoloOnnxDetector(EarParams(model_path=str(path), class_ids=[0]))
    assert not np.any(np.isclose(det0.propose(image)[:, 4], 0.855))
    # max_det caps the final boxes (highest scores first)
    det1 = YoloOnnxDetector(EarParams(model_path=str(path), max_det=1))
    np.testing.assert_allclose(det1.predict(image)[0, 4], 0.855, atol=1e-6)


def test_yolov8_layout_matches_v5(tmp_path, onnx_graphs):
    rows = v5_rows()
    # v8: no objectness; put obj x cls in the class columns, channels first (1, 4 + nc, N)
    v8 = np.concatenate([rows[:, :4], rows[:, 4:5] * rows[:, 5:]], axis=1).T[None]
    n_anchor = 300  # pad with zero-score anchors so N > 4 + nc like a real export
    v8 = np.concatenate([v8, np.zeros((1, 6, n_anchor), np.float32)], axis=2)
    p5 = onnx_graphs["constant"](tmp_path / "v5.onnx", v5_output(rows))
    p8 = onnx_graphs["constant"](tmp_path / "v8.onnx", v8)
    image = np.zeros((700, 500, 3), np.uint8)
    a = YoloOnnxDetector(EarParams(model_path=str(p5))).predict(image)
    b = YoloOnnxDetector(EarParams(model_path=str(p8))).predict(image)
    np.testing.assert_allclose(a, b, atol=1e-6)
    forced = YoloOnnxDetector(EarParams(model_path=str(p8), output_format="yolov8"))
    np.testing.assert_allclose(forced.predict(image), b, atol=TOL)


def test_end2end_output_and_clipping(tmp_path, onnx_graphs):
    out = np.array([[[100, 200, 300, 260, 0.9, 0], [-50, 900, 200, 1100, 0.5, 0]]], np.float32)
    path = onnx_graphs["constant"](tmp_path / "e2e.onnx", out)
    det = YoloOnnxDetector(EarParams(model_path=str(path), output_format="end2end"))
    image = np.zeros((1280, 1280, 3), np.uint8)  # scale 0.8, no padding
    got = det.predict(image)
    want = np.array([[125, 250, 375, 325, 0.9], [0, 1125, 250, 1280, 0.5]])
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_preprocessing_rgb_order_scale_and_padding(tmp_path, onnx_graphs):
    """Objectness = mean of input channel 0: checks RGB order, /255 and the 114 padding."""
    path = onnx_graphs["mean_red"](tmp_path / "red.onnx", [512, 512, 64, 64], dynamic=True)
    det = YoloOnnxDetector(EarParams(model_path=str(path), conf_threshold=0.0))
    assert det.input_size == (1024, 1024)  # dynamic axes: the default size
    red = np.zeros((1024, 1024, 3), np.uint8)
    red[..., 0] = 255
    np.testing.assert_allclose(det.propose(red)[0, 4], 1.0, atol=1e-6)
    blue = np.zeros((1024, 1024, 3), np.uint8)
    blue[..., 2] = 255
    assert det.propose(blue)[0, 4] == pytest.approx(0.0, abs=1e-7)
    # half of the letterboxed input is padding at 114 / 255
    # float32 mean over 3 M values in onnxruntime: ~4e-4 off; 1 grey level is 3.9e-3
    np.testing.assert_allclose(det.propose(red[:512])[0, 4], 0.5 + 0.5 * 114 / 255, atol=1e-3)
    sized = YoloOnnxDetector(
        EarParams(model_path=str(path), input_size=[640, 640], conf_threshold=0.0)
    )
    assert sized.input_size == (640, 640)
    # a red image with no box above the threshold: nothing
    high = YoloOnnxDetector(EarParams(model_path=str(path), conf_threshold=0.5))
    assert len(high.predict(blue)) == 0


def test_decode_rejects_bad_shapes():
    with pytest.raises(ValueError, match="batch size 1"):
        decode_yolo_output(np.zeros((2, 10, 6)))
    with pytest.raises(ValueError, match="class_ids"):
        decode_yolo_output(np.zeros((1, 10, 6)), "yolov5", class_ids=[3])
    assert decode_yolo_output(np.zeros((1, 10, 6)), "yolov5").shape == (0, 5)


def test_mask_output_is_mapped_back_through_the_letterbox(tmp_path, onnx_graphs):
    """An ``ear_mask`` output (here: the red channel over 4 x 4 cells) comes back as an
    H x W probability of the image: the letterbox padding cut off, the scale undone."""
    out = np.array([[[100, 200, 300, 260, 0.9, 0]]], np.float32)
    path = onnx_graphs["red_mask"](tmp_path / "mask.onnx", out)
    det = YoloOnnxDetector(EarParams(model_path=str(path), output_format="end2end"))
    assert det.has_mask
    image = np.zeros((512, 1024, 3), np.uint8)  # letterbox: scale 1, 256 px pad top/bottom
    image[100:300, 600:900, 0] = 255
    boxes, prob = det.propose_with_mask(image)
    assert prob.shape == (512, 1024) and prob.dtype == np.float32
    np.testing.assert_allclose(boxes, det.propose(image))
    # cells are 4 px: away from the blob edge by >= 4 px the probability is exact
    assert (prob[108:292, 608:892] > 0.999).all()
    # (the first cell row borders the grey padding, which the bilinear scaling mixes in)
    assert (prob[4:92] < 1e-6).all() and (prob[4:-4, :592] < 1e-6).all()
    assert (prob[:4] > 0).any()  # the padding does bleed into the border cells
    # a model without the output: no map
    plain = onnx_graphs["constant"](tmp_path / "plain.onnx", out)
    det0 = YoloOnnxDetector(EarParams(model_path=str(plain), output_format="end2end"))
    assert not det0.has_mask and det0.propose_with_mask(image)[1] is None
