"""Label readers on the real GWHD samples, detection metrics against pycocotools, pixel
metrics, and the file-level entry points (detect_images, evaluate_folder)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from phenofuse.ears import EarImageError, EarParams, YoloOnnxDetector, detect_images
from phenofuse.ears.batch import evaluate_folder, read_rgb
from phenofuse.ears.datasets import (
    LabelFormatError,
    read_coco_json,
    read_gwhd_csv,
    read_labels,
    read_yolo_labels,
)
from phenofuse.ears.metrics import (
    coco_average_precision,
    evaluate_predictions,
    fixed_pixel_positions,
    mask_pixel_metrics,
    match_boxes,
    point_pixel_metrics,
)

# Counts from the SOURCE.md of each sample.
GWHD2021 = {"0b1aa5d3": 9, "bf8d5008": 14, "0b7c6d1d": 16, "0c28d728": 23, "a0089f79": 15}
GWHD2020 = {
    "0a3ff84a7": 20,
    "0dc9eb168": 63,
    "3c1168fe0": 55,
    "0a10cd864": 12,
    "0a4dc77c7": 15,
    "0a73f8a0f": 23,
    "0a97d54ae": 30,
}


def test_gwhd2021_csv(shared_data):
    labels = read_gwhd_csv(shared_data / "gwhd2021_sample" / "labels.csv")
    counts = {k[:8]: v.count for k, v in labels.items()}
    assert counts == GWHD2021 and sum(counts.values()) == 77
    widths = np.concatenate([v.boxes[:, 2] - v.boxes[:, 0] for v in labels.values()])
    assert widths.min() == 29 and widths.max() == 249  # SOURCE.md: widths 29-249 px


def test_gwhd2020_csv_and_yolo_agree(shared_data):
    root = shared_data / "gwhd2020_kaggle_sample"
    csv_labels = read_gwhd_csv(root / "labels.csv")
    yolo = read_yolo_labels(root / "labels", root)
    assert {k.split(".")[0]: v.count for k, v in csv_labels.items()} == GWHD2020
    assert sum(v.count for v in yolo.values()) == 218
    for name, lab in csv_labels.items():
        assert (yolo[name].width, yolo[name].height) == (lab.width, lab.height)
        # YOLO values are multiples of 1/2048: exact on 1024 px, x 0.625 on 640 px
        np.testing.assert_allclose(yolo[name].boxes, lab.boxes, atol=1e-9)


def test_coco_round_trip_and_errors(shared_data, tmp_path):
    labels = read_gwhd_csv(shared_data / "gwhd2021_sample" / "labels.csv")
    images, anns = [], []
    for i, (name, lab) in enumerate(sorted(labels.items())):
        images.append({"id": i, "file_name": name, "width": 1024, "height": 1024})
        for b in lab.boxes:
            anns.append(
                {
                    "id": len(anns),
                    "image_id": i,
                    "category_id": 1,
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                }
            )
    path = tmp_path / "coco.json"
    path.write_text(
        json.dumps(
            {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "wheat_head"}]}
        )
    )
    coco = read_labels(path, "coco")
    assert sum(v.count for v in coco.values()) == 77
    for name, lab in labels.items():
        np.testing.assert_allclose(coco[name].boxes, lab.boxes)
    assert sum(v.count for v in read_coco_json(path, category_ids=[2]).values()) == 0
    bad = tmp_path / "bad.csv"
    bad.write_text("image_name,BoxesString\na.png,1 2 3\n")
    with pytest.raises(LabelFormatError, match="row 2"):
        read_gwhd_csv(bad)
    empty = tmp_path / "empty.csv"
    empty.write_text("image_name,BoxesString,domain\na.png,no_box,4\n")
    assert read_gwhd_csv(empty)["a.png"].count == 0


def random_case(rng, n_img=6):
    truths, preds = {}, {}
    for i in range(n_img):
        n = int(rng.integers(0, 25))
        xy = rng.uniform(0, 900, (n, 2))
        wh = rng.uniform(20, 120, (n, 2))
        t = np.column_stack([xy, xy + wh])
        p = []
        for b in t:
            if rng.random() < 0.85:  # detected, with jitter
                j = rng.normal(0, 0.12, 4) * np.r_[b[2] - b[0], b[3] - b[1]].repeat(2)
                p.append([*(b + j), rng.uniform(0.3, 1.0)])
        for _ in range(int(rng.integers(0, 6))):  # false positives
            xy0 = rng.uniform(0, 900, 2)
            p.append([*xy0, *(xy0 + rng.uniform(20, 120, 2)), rng.uniform(0.0, 0.7)])
        truths[f"im{i}"] = t
        preds[f"im{i}"] = np.asarray(p, float).reshape(-1, 5)
    return preds, truths


def pycocotools_reference(preds, truths, ious):
    names = sorted(truths)
    gt = {
        "images": [{"id": i} for i in range(len(names))],
        "categories": [{"id": 1}],
        "annotations": [],
    }
    dets = []
    for i, n in enumerate(names):
        for b in truths[n]:
            w, h = b[2] - b[0], b[3] - b[1]
            gt["annotations"].append(
                {
                    "id": len(gt["annotations"]) + 1,
                    "image_id": i,
                    "category_id": 1,
                    "bbox": [b[0], b[1], w, h],
                    "area": w * h,
                    "iscrowd": 0,
                }
            )
        for b in preds[n]:
            dets.append(
                {
                    "image_id": i,
                    "category_id": 1,
                    "score": b[4],
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                }
            )
    coco = COCO()
    coco.dataset = gt
    coco.createIndex()
    ev = COCOeval(coco, coco.loadRes(dets), "bbox")
    ev.params.iouThrs = np.array(ious)
    ev.params.maxDets = [100]
    ev.evaluate()
    ev.accumulate()
    p = ev.eval["precision"][:, :, 0, 0, 0]
    # TP at IoU 0.5 from COCOeval's own matching (area range "all")
    tp = sum(
        int((e["dtMatches"][0] > 0).sum())
        for e in ev.evalImgs
        if e and e["aRng"] == ev.params.areaRng[0]
    )
    return [float(p[t][p[t] > -1].mean()) for t in range(len(ious))], tp


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_ap_and_matching_agree_with_pycocotools(seed, capsys):
    rng = np.random.default_rng(seed)
    preds, truths = random_case(rng)
    ious = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
    ref_ap, ref_tp = pycocotools_reference(preds, truths, ious)
    capsys.readouterr()
    ours = coco_average_precision(preds, truths, ious)
    assert capsys.readouterr().out == ""  # pure: COCOeval's prints are swallowed
    np.testing.assert_allclose(list(ours["ap"].values()), ref_ap, atol=1e-12)
    tp = sum(match_boxes(preds[n], truths[n], 0.5).tp for n in truths)
    assert tp == ref_tp
    res = evaluate_predictions(preds, truths)
    o = res["overall"]
    assert o["tp"] == ref_tp and o["tp"] + o["fn"] == o["n_truth"]
    assert o["accuracy"] == pytest.approx(o["tp"] / (o["tp"] + o["fp"] + o["fn"]))
    assert o["ap50"] == pytest.approx(ref_ap[0]) and o["map50_75"] == pytest.approx(np.mean(ref_ap))
    json.dumps(res)  # JSON-able (NaN -> None)


def test_detection_metrics_simple_cases():
    truth = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)
    perfect = np.column_stack([truth, [0.9, 0.8]])
    r = evaluate_predictions({"a": perfect}, {"a": truth})["overall"]
    assert (r["tp"], r["fp"], r["fn"], r["f1"], r["ap50"]) == (2, 0, 0, 1.0, 1.0)
    # a low-scored false positive after both true positives leaves AP at 1
    fp_low = np.vstack([perfect, [50, 50, 60, 60, 0.1]])
    r = evaluate_predictions({"a": fp_low}, {"a": truth})["overall"]
    assert (r["tp"], r["fp"], r["precision"], r["ap50"]) == (2, 1, 2 / 3, 1.0)
    # IoU exactly 0.5 counts as a match
    m = match_boxes(np.array([[0, 0, 10, 20, 1.0]]), np.array([[0, 0, 10, 10]]), 0.5)
    assert m.tp == 1
    # an image without labels nor predictions: undefined scores are None
    r = evaluate_predictions({}, {"empty": np.zeros((0, 4))})
    assert r["images"]["empty"]["precision"] is None and r["overall"]["ap50"] is None


def test_pixel_metrics():
    pred = np.zeros((10, 10), bool)
    truth = np.zeros((10, 10), bool)
    pred[0:5, 0:5] = True  # 25
    truth[0:5, 2:7] = True  # 25, overlap 15
    m = mask_pixel_metrics(pred, truth)
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (15, 10, 10, 65)
    assert m["f1"] == pytest.approx(0.6) and m["accuracy"] == pytest.approx(0.8)
    pts = fixed_pixel_positions((2048, 2560))
    assert pts.shape == (18, 2) and len({tuple(p) for p in pts}) == 18
    mask = np.zeros((2048, 2560), bool)
    mask[pts[:6, 0], pts[:6, 1]] = True  # first row of points is ear in the prediction
    labels = np.array([2] * 4 + [1] * 2 + [2] * 2 + [1] * 8 + [3] * 2)
    r = point_pixel_metrics(mask, pts, labels)
    # tp 4, fp 2, fn 2, tn 8, 2 undecided left out
    assert (r["tp"], r["fp"], r["fn"], r["tn"], r["n_undecided"]) == (4, 2, 2, 8, 2)
    assert r["precision"] == pytest.approx(4 / 6) and r["accuracy"] == pytest.approx(12 / 16)
    assert r["f1"] == pytest.approx(8 / 12)
    with pytest.raises(ValueError):
        point_pixel_metrics(mask, pts, np.full(18, 4))


def test_detect_images_errors_and_empty(tmp_path, onnx_graphs):
    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = [512, 512, 100, 60, 0.9, 1.0]
    model = onnx_graphs["constant"](tmp_path / "m.onnx", out)
    empty_model = onnx_graphs["constant"](tmp_path / "e.onnx", np.zeros((1, 300, 6), np.float32))
    img = np.full((1024, 1024, 3), 90, np.uint8)
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    p = EarParams(model_path=str(model), tiling="none")
    res = detect_images([good], YoloOnnxDetector(p), p)
    assert res[str(good)]["count"] == 1
    np.testing.assert_allclose(res[str(good)]["boxes"][0], [462, 482, 562, 542, 0.9], atol=1e-6)
    pe = EarParams(model_path=str(empty_model), tiling="none")
    seg = detect_images([good], YoloOnnxDetector(pe), pe, segment=True)[str(good)]
    assert seg.pop("tiling")["requested"] == "none"  # the tiling used, recorded
    assert seg == {"boxes": [], "count": 0, "corrected_count": 0, "masks_rejected": 0}
    corrupt = tmp_path / "corrupt.jpg"
    corrupt.write_bytes(b"\xff\xd8\xff garbage")
    for bad in (corrupt, tmp_path / "zero.png", tmp_path / "missing.png"):
        if bad.name == "zero.png":
            bad.write_bytes(b"")
        with pytest.raises(EarImageError) as err:
            detect_images([good, bad], YoloOnnxDetector(p), p)
        assert err.value.path == str(bad) and str(bad) in str(err.value)


def test_read_rgb_channels(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "a.png"), rgb[..., ::-1])
    assert (read_rgb(tmp_path / "a.png")[..., 0] == 200).all()
    grey16 = np.full((4, 5), 4095, np.uint16)  # 12-bit white in a 16-bit file
    cv2.imwrite(str(tmp_path / "g.tif"), grey16)
    assert (read_rgb(tmp_path / "g.tif") == 255).all()


def test_evaluate_folder_on_gwhd2020(shared_data, tmp_path, onnx_graphs):
    """The evaluate entry point runs end to end on real files (constant model: 1 box)."""
    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = [512, 512, 100, 60, 0.9, 1.0]
    model = onnx_graphs["constant"](tmp_path / "m.onnx", out)
    p = EarParams(model_path=str(model), tiling="none")
    root = shared_data / "gwhd2020_kaggle_sample"
    res = evaluate_folder(root, root / "labels.csv", "gwhd", YoloOnnxDetector(p), p)
    o = res["overall"]
    assert o["n_images"] == 7 and o["n_truth"] == 218 and o["n_pred"] == 7
    assert o["tp"] + o["fn"] == 218 and o["tp"] + o["fp"] == 7
    assert res["missing_images"] == [] and json.dumps(res)
    yolo = evaluate_folder(root, root / "labels", "yolo", YoloOnnxDetector(p), p)
    assert yolo["overall"] == o
