"""Benchmark: the bundled ear model (EarNet, ONNX) — speed and accuracy, in one run.

1. Speed: one simulated 2560 x 2048 capture through the whole ear stage (four thesis tiles,
   onnxruntime on the CPU provider with 2 threads, merge, the model's masks, junction fill,
   count correction, density), median of repeats, with the ratio against a baseline run in
   the same process (sorting one 1280 x 1024 float32 image) so numbers compare across
   machines. Target: <= 2 s per capture on 2 cores.
2. Simulator, held-out seeds (never rendered for training: training used seeds 1000-1059,
   validation 5000-5007), heading -> maturity, clear / thin cloud / overcast, awned and
   awnless: box precision / recall / F1 at IoU 0.5 (barely visible ears are ignore
   regions), count error, pixel mask F1, ears per m² with the true depth map standing in for
   stereo; NMS and WBF merging, and the model's masks against Otsu's, in the same run.
3. Real images: ``gwhd2021_sample`` (EVALUATION ONLY: never trained, tuned or selected on)
   and ``gwhd2020_kaggle_sample`` (in the training set: a sanity check), F1 and AP@0.5.

Run: ``.venv/bin/python benchmarks/ears.py [--captures 6] [--repeats 3] [--json out.json]
[--figure docs/img/ears_masks.jpg]``
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from phenofuse.ears import EarParams, ears_capture, make_detector
from phenofuse.ears.batch import evaluate_folder
from phenofuse.ears.simdata import evaluate_simulated, simulated_ear_images

THREADS = 2
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
HFOV, VFOV = 44.3, 33.6


def held_out_conditions(n: int) -> list[dict]:
    """Held-out captures: seeds 9000+, stages spread over heading -> maturity."""
    stages = np.linspace(58.0, 88.0, n)
    clouds = [0.0, 0.95, 0.4]
    return [
        {
            "stage_bbch": float(stages[i]),
            "cloudiness": clouds[i % 3],
            "awns": bool(i % 2),
            "seed": 9000 + i,
        }
        for i in range(n)
    ]


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def baseline(repeats: int) -> float:
    a = np.random.default_rng(0).random((1024, 1280), np.float32)
    return timed(lambda: np.sort(a, axis=None), repeats)


def figure(im, det, path: Path, window=(900, 600, 1900, 1400)) -> None:
    """Side by side on a crop of a held-out capture: the truth (ear pixels, labelled boxes)
    and the ear stage (the model's box masks, detected boxes), display gamma 0.5."""
    import cv2

    from phenofuse.ears.count import to_uint8

    res = ears_capture(
        im.rgb,
        det,
        EarParams(threads=THREADS),
        im.depth,
        hfov_deg=HFOV,
        vfov_deg=VFOV,
        bit_depth=12,
    )
    u8, _ = to_uint8(im.rgb, 12)
    base = np.clip(255 * (u8 / 255.0) ** 0.5, 0, 255).astype(np.uint8)
    x0, y0, x1, y1 = window
    panels = []
    for mask, boxes, colour in (
        (im.ear_mask, im.boxes, (255, 220, 0)),
        (res.mask, res.boxes, (255, 60, 60)),
    ):
        a = base.copy()
        a[mask] = (0.45 * a[mask] + 0.55 * np.array(colour)).astype(np.uint8)
        for b in boxes:
            cv2.rectangle(a, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), colour, 3)
        panels.append(a[y0:y1, x0:x1])
    gap = np.full((y1 - y0, 12, 3), 255, np.uint8)
    out = np.concatenate([panels[0], gap, panels[1]], axis=1)
    out = cv2.resize(out, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), cv2.cvtColor(out, cv2.COLOR_RGB2BGR))
    print(f"figure -> {path} ({im.name}: truth left, ear stage right)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--figure",
        type=Path,
        default=None,
        help="image file (docs/img/ears_masks.jpg): boxes and masks on a held-out crop",
    )
    args = ap.parse_args()

    params = EarParams(threads=THREADS)
    det = make_detector(params)
    images = list(simulated_ear_images(held_out_conditions(args.captures)))

    base = baseline(args.repeats)
    im = images[0]
    t_stage = timed(
        lambda: ears_capture(
            im.rgb, det, params, im.depth, hfov_deg=HFOV, vfov_deg=VFOV, bit_depth=12
        ),
        args.repeats,
    )
    from phenofuse.ears.count import detect_ears, to_uint8

    u8, _ = to_uint8(im.rgb, 12)
    t_detect = timed(lambda: detect_ears(u8, det, params), args.repeats)
    speed = {
        "baseline_sort_1280x1024_s": base,
        "detect_4_tiles_s": t_detect,
        "ear_stage_s": t_stage,
    }
    print(f"ear stage, 2560 x 2048 capture, bundled EarNet, onnxruntime CPU {THREADS} threads")
    print(f"{'step':30s} {'s':>8s} {'x baseline':>11s}")
    for k, v in speed.items():
        print(f"{k[:-2]:30s} {v:8.3f} {v / base:11.1f}")

    sim = {}
    for key, merge, seg in (
        ("nms+model", "nms", "model"),
        ("wbf+model", "wbf", "model"),
        ("nms+otsu", "nms", "otsu"),
    ):
        p = EarParams(threads=THREADS, merge_method=merge, segment_method=seg)
        t0 = time.perf_counter()
        sim[key] = evaluate_simulated(images, det, p, HFOV, VFOV, depth=[i.depth for i in images])
        sim[key]["seconds_per_capture"] = (time.perf_counter() - t0) / len(images)
    print(f"\nsimulator, {len(images)} held-out full-resolution captures (true depth as stereo)")
    print(
        f"{'merge+masks':12s} {'P':>6s} {'R':>6s} {'F1':>6s} {'count err':>9s} {'mask F1':>8s} "
        f"{'density err':>11s} {'s/capture':>9s}"
    )
    for m, r in sim.items():
        o = r["overall"]
        print(
            f"{m:12s} {o['precision']:6.3f} {o['recall']:6.3f} {o['f1']:6.3f} "
            f"{o['count_error_mean_abs']:9.3f} {o['mask_f1']:8.3f} "
            f"{o['density_error_mean_abs']:11.3f} {r['seconds_per_capture']:9.2f}"
        )
    print(f"\n{'image (nms+model)':40s} {'F1':>6s} {'count':>6s} {'truth':>6s} {'dens.err':>8s}")
    for r in sim["nms+model"]["images"]:
        print(
            f"{r['name']:40s} {r['f1']:6.3f} {r['count']:6d} {r['true_count']:6d} "
            f"{r['density_error']:8.3f}"
        )

    real = {}
    for name in ("gwhd2021_sample", "gwhd2020_kaggle_sample"):
        folder = SHARED / name
        if not folder.is_dir():
            continue
        res = evaluate_folder(
            folder, folder / "labels.csv", "gwhd", det, EarParams(threads=THREADS, tiling="none")
        )
        low = EarParams(threads=THREADS, tiling="none", conf_threshold=0.05)
        res_ap = evaluate_folder(folder, folder / "labels.csv", "gwhd", make_detector(low), low)
        real[name] = {
            **{k: res["overall"][k] for k in ("n_truth", "n_pred", "tp", "fp", "fn")},
            "precision": res["overall"]["precision"],
            "recall": res["overall"]["recall"],
            "f1": res["overall"]["f1"],
            "ap50": res_ap["overall"]["ap50"],
            "map50_75": res_ap["overall"]["map50_75"],
        }
    print(f"\n{'real set':26s} {'P':>6s} {'R':>6s} {'F1':>6s} {'AP50':>6s} {'heads':>6s}")
    for name, r in real.items():
        print(
            f"{name:26s} {r['precision']:6.3f} {r['recall']:6.3f} {r['f1']:6.3f} "
            f"{r['ap50']:6.3f} {r['n_truth']:6d}"
        )

    if args.figure:
        figure(images[min(3, len(images) - 1)], det, args.figure)
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                    "machine": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(),
                    "speed": speed,
                    "simulator": sim,
                    "real": real,
                },
                indent=2,
                default=float,
            )
        )


if __name__ == "__main__":
    main()
