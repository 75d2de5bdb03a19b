"""Benchmark: the ear stage of one 2560 x 2048 capture, and WBF vs NMS box merging.

1. Speed (speed only: the model has random weights and detects nothing meaningful): a
   YOLO-like ONNX graph of realistic size (nano class: 9 strided 3 x 3 conv + SiLU layers,
   three detection heads at strides 8 / 16 / 32, ~1.2 M parameters, ~7.5 GFLOP per
   1024 x 1024 tile, YOLOv5 output layout (1, 21504, 6)) built with onnx.helper, run by
   onnxruntime on the CPU provider with 2 threads over the four thesis tiles + merging
   (NMS and WBF); then the box masks (GrabCut and Otsu) of 400 synthetic ears on a synthetic
   canopy, the tile-mask assembly with the junction fill and the density. Seconds per
   capture are medians of repeats, printed with the ratio against a baseline run in the same
   process (sorting one 1280 x 1024 float32 image), so numbers compare across machines.
2. Accuracy of the merge on synthetic detections: known truth boxes (dense, some
   overlapping), each seen as a cluster of noisy duplicated proposals whose score falls with
   their error, plus missed ears and low-scored false positives; merged by WBF or NMS at
   several IoU thresholds, scored with AP@0.5, mAP@0.5:0.75 and F1 at IoU 0.5
   (phenofuse.ears.metrics, pycocotools).

Run: ``.venv/bin/python benchmarks/ears.py [--repeats 3] [--json out.json]``
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from phenofuse.ears import (
    EarParams,
    YoloOnnxDetector,
    assemble_masks,
    detect_ears,
    ear_density,
    make_tiles,
    merge_boxes,
    segment_boxes,
)
from phenofuse.ears.metrics import evaluate_predictions

THREADS = 2
LAYERS = [
    (3, 16),
    (16, 32),
    (32, 32),
    (32, 64),
    (64, 64),
    (64, 128),
    (128, 128),
    (128, 256),
    (256, 256),
]
STRIDE2 = {0, 1, 3, 5, 7}  # layers that halve the resolution
HEADS = {4: 8, 6: 16, 8: 32}  # layer index -> stride of its detection head


def yolo_like_model(path: Path, obj_bias: float, seed: int = 0, size: int = 1024) -> Path:
    """Random-weight YOLO-like graph (see the module docstring); returns ``path``."""
    rng = np.random.default_rng(seed)
    inits, nodes = [], []
    x = "images"
    heads = []
    for i, (cin, cout) in enumerate(LAYERS):
        w = rng.normal(0, np.sqrt(2.0 / (9 * cin)), (cout, cin, 3, 3)).astype(np.float32)
        inits += [
            numpy_helper.from_array(w, f"w{i}"),
            numpy_helper.from_array(np.zeros(cout, np.float32), f"b{i}"),
        ]
        s = 2 if i in STRIDE2 else 1
        nodes += [
            helper.make_node(
                "Conv",
                [x, f"w{i}", f"b{i}"],
                [f"c{i}"],
                kernel_shape=[3, 3],
                strides=[s, s],
                pads=[1, 1, 1, 1],
            ),
            helper.make_node("Sigmoid", [f"c{i}"], [f"s{i}"]),
            helper.make_node("Mul", [f"c{i}", f"s{i}"], [f"a{i}"]),
        ]
        x = f"a{i}"
        if i in HEADS:
            hw = rng.normal(0, 1.5 / np.sqrt(cout), (6, cout, 1, 1)).astype(np.float32)
            hb = np.array([0, 0, -1, -1, obj_bias, 2.0], np.float32)
            inits += [
                numpy_helper.from_array(hw, f"hw{i}"),
                numpy_helper.from_array(hb, f"hb{i}"),
                numpy_helper.from_array(np.array([1, 6, -1], np.int64), f"hs{i}"),
            ]
            nodes += [
                helper.make_node("Conv", [x, f"hw{i}", f"hb{i}"], [f"h{i}"], kernel_shape=[1, 1]),
                helper.make_node("Reshape", [f"h{i}", f"hs{i}"], [f"r{i}"]),
            ]
            heads.append(f"r{i}")
    scale = np.array([size, size, 160, 160, 1, 1], np.float32).reshape(1, 1, 6)
    inits.append(numpy_helper.from_array(scale, "scale"))
    nodes += [
        helper.make_node("Concat", heads, ["cat"], axis=2),
        helper.make_node("Transpose", ["cat"], ["t"], perm=[0, 2, 1]),
        helper.make_node("Sigmoid", ["t"], ["sig"]),
        helper.make_node("Mul", ["sig", "scale"], ["output0"]),
    ]
    n = sum((size // s) ** 2 for s in HEADS.values())
    graph = helper.make_graph(
        nodes,
        "yolo_like",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, n, 6])],
        initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def synthetic_canopy(n_ears: int = 400, seed: int = 0, shape=(2048, 2560)):
    """uint8 RGB canopy with ``n_ears`` yellowish ellipses, their boxes (x0 y0 x1 y1 0.9)
    and the bool ear mask."""
    rng = np.random.default_rng(seed)
    img = np.empty((*shape, 3), np.float32)
    img[:] = (40, 110, 30)
    img += rng.normal(0, 8, img.shape)
    boxes = []
    truth = np.zeros(shape, np.uint8)
    for _ in range(n_ears):
        c = (int(rng.uniform(40, shape[1] - 40)), int(rng.uniform(40, shape[0] - 40)))
        axes = (int(rng.uniform(30, 48)), int(rng.uniform(12, 17)))
        ang = float(rng.uniform(0, 180))
        m = np.zeros(shape, np.uint8)
        x0, y0 = max(c[0] - 60, 0), max(c[1] - 60, 0)
        sub = m[y0 : c[1] + 60, x0 : c[0] + 60]
        cv2.ellipse(sub, (c[0] - x0, c[1] - y0), axes, ang, 0, 360, 1, -1)
        ys, xs = np.nonzero(sub)
        cv2.ellipse(img, c, axes, ang, 0, 360, (200, 180, 60), -1)
        cv2.ellipse(truth, c, axes, ang, 0, 360, 1, -1)
        boxes.append(
            [xs.min() + x0 - 3, ys.min() + y0 - 3, xs.max() + x0 + 4, ys.max() + y0 + 4, 0.9]
        )
    img += rng.normal(0, 6, img.shape) * (truth[..., None] > 0)  # texture on the ears
    boxes = np.asarray(boxes, np.float64)
    return np.clip(img, 0, 255).astype(np.uint8), boxes, truth.astype(bool)


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def speed(repeats: int, tmp: Path) -> dict:
    rng = np.random.default_rng(1)
    img, ear_boxes, truth = synthetic_canopy()
    # objectness bias tuned so ~2 % of the 21504 anchors pass conf 0.25 (~430 per tile)
    probe = yolo_like_model(tmp / "probe.onnx", 0.0)
    det = YoloOnnxDetector(EarParams(model_path=str(probe), conf_threshold=0.0, threads=THREADS))
    tile = cv2.resize(img[:1024, :1280], (1024, 1024), interpolation=cv2.INTER_AREA)
    x, _ = det.preprocess(tile)
    (out,) = det.session.run(None, {det.input_name: x})
    o = np.clip(out[0, :, 4], 1e-6, 1 - 1e-6)
    logit = np.log(o / (1 - o))
    need = 0.25 / float(np.median(out[0, :, 5]))  # objectness giving score 0.25
    bias = float(np.log(need / (1 - need)) - np.quantile(logit, 0.98))
    model = yolo_like_model(tmp / "yolo_like.onnx", bias)
    res = {}
    baseline_img = rng.random((1024, 1280), np.float32)
    res["baseline_sort_1280x1024_s"] = timed(lambda: np.sort(baseline_img, axis=None), repeats)
    for method in ("nms", "wbf"):
        p = EarParams(model_path=str(model), threads=THREADS, merge_method=method)
        d = YoloOnnxDetector(p)
        n_prop = len(d.propose(tile))
        res["proposals_per_tile"] = n_prop
        res[f"detect_4_tiles_{method}_s"] = timed(lambda d=d, p=p: detect_ears(img, d, p), repeats)
        res[f"boxes_{method}"] = len(detect_ears(img, d, p).boxes)
    p = EarParams(model_path=str(model), threads=THREADS)
    d = YoloOnnxDetector(p)
    tile_x, _ = d.preprocess(tile)
    res["inference_1_tile_s"] = timed(lambda: d.session.run(None, {d.input_name: tile_x}), repeats)
    tiles = make_tiles(img.shape, p)
    ti = np.array(
        [
            next(
                k
                for k, t in enumerate(tiles)
                if t.x0 <= (b[0] + b[2]) / 2 < t.x1 and t.y0 <= (b[1] + b[3]) / 2 < t.y1
            )
            for b in ear_boxes
        ]
    )
    for k, t in enumerate(tiles):  # clip each ear box to its tile, as detections are
        sel = ti == k
        ear_boxes[sel, 0:3:2] = np.clip(ear_boxes[sel, 0:3:2], t.x0, t.x1)
        ear_boxes[sel, 1:4:2] = np.clip(ear_boxes[sel, 1:4:2], t.y0, t.y1)
    regions = [(tiles[k].x0, tiles[k].y0, tiles[k].x1, tiles[k].y1) for k in ti]
    for method in ("grabcut", "otsu"):
        ps = EarParams(segment_method=method, segment_channel="lab_b")
        res[f"masks_400_ears_{method}_s"] = timed(
            lambda ps=ps: segment_boxes(img, ear_boxes, ps, regions), repeats
        )
        bm = segment_boxes(img, ear_boxes, ps, regions)
        a = assemble_masks(img.shape, bm, ti, tiles, ps.junction_fill_px, ps.connectivity)
        res[f"mask_iou_{method}"] = float((a.mask & truth).sum() / (a.mask | truth).sum())
    bms = segment_boxes(img, ear_boxes, p, regions)
    res["masks_rejected_grabcut"] = int(sum(not b.accepted for b in bms))
    depth = np.full((1024, 1280), 1.5, np.float32)

    def assemble():
        a = assemble_masks(img.shape, bms, ti, tiles, p.junction_fill_px, p.connectivity)
        ear_density(len(bms) - a.excess_parts, a.mask, p, depth, hfov_deg=44.3, vfov_deg=33.6)

    res["assemble_count_density_s"] = timed(assemble, repeats)
    res["capture_total_s"] = (
        res["detect_4_tiles_nms_s"]
        + res["masks_400_ears_grabcut_s"]
        + res["assemble_count_density_s"]
    )
    return res


def synthetic_detections(seed: int, n_img: int = 12, n_ears: int = 150):
    """Truth boxes and noisy duplicated proposals (see the module docstring)."""
    rng = np.random.default_rng(seed)
    truths, props = {}, {}
    for i in range(n_img):
        c = rng.uniform(40, 1000, (n_ears, 2))
        wh = rng.uniform(25, 90, (n_ears, 2))
        t = np.column_stack([c - wh / 2, c + wh / 2]).clip(0, 1024)
        rows = []
        for b, size in zip(t, wh, strict=True):
            if rng.random() < 0.06:  # missed
                continue
            quality = rng.uniform(0.5, 1.0)
            for _ in range(1 + rng.poisson(6)):
                err = rng.normal(0, 0.08, 4)
                jb = b + err * np.r_[size, size]
                s = quality * np.exp(-8 * np.abs(err).mean()) + rng.normal(0, 0.05)
                rows.append([*jb, s])
        for _ in range(int(0.15 * n_ears)):  # false positives: low-scored, small clusters
            c0 = rng.uniform(40, 1000, 2)
            wh0 = rng.uniform(25, 90, 2)
            base = np.r_[c0 - wh0 / 2, c0 + wh0 / 2]
            for _ in range(1 + rng.poisson(1.5)):
                rows.append([*(base + rng.normal(0, 4, 4)), rng.uniform(0.25, 0.5)])
        r = np.asarray(rows)
        r = r[r[:, 4] >= 0.25]  # the detector's confidence threshold
        truths[f"im{i}"] = t
        props[f"im{i}"] = r
    return truths, props


def merge_accuracy() -> list[dict]:
    truths, props = synthetic_detections(0)
    out = []
    for method, thr in [
        ("nms", 0.45),
        ("nms", 0.55),
        ("nms", 0.65),
        ("wbf", 0.45),
        ("wbf", 0.55),
        ("wbf", 0.65),
    ]:
        p = EarParams(merge_method=method, merge_iou_threshold=thr)
        preds = {k: merge_boxes(v, 1024, 1024, p) for k, v in props.items()}
        o = evaluate_predictions(preds, truths)["overall"]
        out.append(
            {
                "method": method,
                "iou_thr": thr,
                "ap50": o["ap50"],
                "map50_75": o["map50_75"],
                "f1": o["f1"],
                "n_pred": o["n_pred"],
                "n_truth": o["n_truth"],
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sp = speed(args.repeats, Path(tmp))
    base = sp["baseline_sort_1280x1024_s"]
    print(
        f"ear stage, 2560 x 2048 capture, onnxruntime CPU {THREADS} threads "
        f"(random-weight YOLO-like graph: SPEED ONLY)"
    )
    print(f"{'step':34s} {'s':>8s} {'x baseline':>11s}")
    for k, v in sp.items():
        if k.endswith("_s"):
            print(f"{k[:-2]:34s} {v:8.3f} {v / base:11.1f}")
    print(
        f"proposals per tile {sp['proposals_per_tile']}, boxes nms {sp['boxes_nms']}, "
        f"wbf {sp['boxes_wbf']}, grabcut masks rejected {sp['masks_rejected_grabcut']}/400"
    )
    print(
        f"mask IoU vs the drawn ears: grabcut {sp['mask_iou_grabcut']:.3f}, "
        f"otsu (lab_b) {sp['mask_iou_otsu']:.3f} (flat yellow synthetic ears favour Otsu)"
    )
    acc = merge_accuracy()
    print(
        "\nmerge accuracy on synthetic noisy duplicated proposals "
        f"({acc[0]['n_truth']} truth boxes, 12 images)"
    )
    print(f"{'method':6s} {'iou':>5s} {'AP50':>7s} {'mAP50:75':>9s} {'F1':>6s} {'boxes':>6s}")
    for r in acc:
        print(
            f"{r['method']:6s} {r['iou_thr']:5.2f} {r['ap50']:7.4f} {r['map50_75']:9.4f} "
            f"{r['f1']:6.3f} {r['n_pred']:6d}"
        )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                    "machine": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(),
                    "speed": sp,
                    "merge_accuracy": acc,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
