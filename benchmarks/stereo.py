"""Stereo stage timings: seconds per pair for each gap-filling mode against plain SGBM.

Run: ``.venv/bin/python benchmarks/stereo.py [--threads 2] [--repeat 3]``

Scenes are rendered with :mod:`phenofuse.stereo.synthetic` (the thesis pair seen from
1.6 m). Three blocks, all in one process so that ratios compare like with like:

1. ``compute_disparity`` on a rectified 1280 x 1024 pair (the thesis' matching size after
   2 x 2 binning; thesis: ~0.8 s per pair on an i5-4200H; target <= 0.6 s with WLS on 2
   cores);
2. the same on a 2560 x 2048 pair (no binning; the thesis found ~10x the time);
3. the whole ``stereo_capture`` (rectification, binning, matching, filling, back-mapping
   to the left grid, height, traits) on 2560 x 2048 input with 2 x 2 binning.

Baseline = plain SGBM: same matcher, no range widening, no sub-pixel refinement, no
filling. Ratios are mode time / baseline time. The numbers, the OpenCV version, the thread
count and the machine's load average (``os.getloadavg``, before and after) are written to
``benchmarks/results/stereo.json`` (``--json`` to change).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from phenofuse.geometry import PinholeCamera
from phenofuse.params.stereo import StereoParams
from phenofuse.stereo import synthetic as syn
from phenofuse.stereo.disparity import bin_image, compute_disparity, to_8bit_pair
from phenofuse.stereo.measure import stereo_capture
from phenofuse.stereo.rectify import rectify_pair

MODES = ("none", "yun", "wls")


def _scene(scale: int):
    left, right = syn.thesis_pair()
    if scale > 1:

        def shrink(c: PinholeCamera) -> PinholeCamera:
            K = c.K.copy()
            K[:2] /= scale
            K[:2, 2] += (1 - scale) / (2 * scale)
            return PinholeCamera(c.name, c.width // scale, c.height // scale, K, c.dist, c.R, c.C)

        left, right = shrink(left), shrink(right)
    patches = syn.demo_scene(1.6)
    tex = syn.random_texture(2048, seed=1)
    il, _, labels = syn.render(left, patches, tex)
    ir, _, _ = syn.render(right, patches, tex)
    return (
        syn.to_digital_numbers(il, 12, seed=1),
        syn.to_digital_numbers(ir, 12, seed=2),
        left,
        right,
        labels,
    )


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


RESULTS: dict = {}


def _disparity_block(title: str, scene, num_d: int, repeat: int) -> None:
    left, right, lcam, rcam, _ = scene
    rect = rectify_pair(lcam, rcam)
    l8, r8 = to_8bit_pair(left, right, 12)
    rl, rr = rect.rectify(l8, r8)
    valid = rect.valid_mask()
    base = StereoParams(num_disparities=num_d, auto_widen=False, subpixel_refine=False, fill="none")
    t_base = _best(lambda: compute_disparity(rl, rr, base, 12, valid), repeat)
    print(f"\n{title}: compute_disparity on {rl.shape[1]} x {rl.shape[0]}, {num_d} disparities")
    print(f"  {'plain SGBM (baseline)':<34s} {t_base:7.3f} s   ratio 1.00")
    block = RESULTS.setdefault(f"compute_disparity_{title.replace(' ', '')}", {})
    block["plain_sgbm_s"] = round(t_base, 4)
    for mode in MODES:
        p = StereoParams(num_disparities=num_d, fill=mode)
        t = _best(lambda p=p: compute_disparity(rl, rr, p, 12, valid), repeat)
        print(f"  {'widen + refine + fill=' + mode:<34s} {t:7.3f} s   ratio {t / t_base:4.2f}")
        block[f"fill_{mode}_s"] = round(t, 4)


def _capture_block(scene, repeat: int) -> None:
    left, right, lcam, rcam, labels = scene
    plant = np.isin(labels, [syn.BOX_LOW, syn.BOX_HIGH, syn.SLOPE_30, syn.SLOPE_45])
    rect = rectify_pair(lcam, rcam)
    rect.left_rectified_coords()  # built once per rig, outside the per-pair time
    rect.rectify(left[..., 0], right[..., 0])
    l8, r8 = to_8bit_pair(left, right, 12)
    rl, rr = rect.rectify(l8, r8)
    rl, rr = bin_image(rl, 2), bin_image(rr, 2)
    valid = bin_image(rect.valid_mask().astype(np.uint8) * 255, 2) == 255
    base = StereoParams(num_disparities=96, auto_widen=False, subpixel_refine=False, fill="none")
    t_base = _best(lambda: compute_disparity(rl, rr, base, 12, valid), repeat)
    print(f"\nstereo_capture on {left.shape[1]} x {left.shape[0]} (2 x 2 binning)")
    print(f"  {'plain SGBM on the binned pair':<34s} {t_base:7.3f} s   ratio 1.00")
    block = RESULTS.setdefault(
        "stereo_capture_2560x2048", {"plain_sgbm_binned_s": round(t_base, 4)}
    )
    for mode in MODES:
        p = StereoParams(fill=mode, camera_ground_distance_m=1.6)
        t = _best(lambda p=p: stereo_capture(left, right, lcam, rcam, p, plant, None, rect), repeat)
        print(f"  {'stereo_capture fill=' + mode:<34s} {t:7.3f} s   ratio {t / t_base:4.2f}")
        block[f"fill_{mode}_s"] = round(t, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2, help="OpenCV threads (default 2)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per timing (median)")
    ap.add_argument(
        "--json",
        type=Path,
        default=Path(__file__).parent / "results" / "stereo.json",
        help="where to write the numbers",
    )
    args = ap.parse_args()
    load_before = os.getloadavg()
    cv2.setNumThreads(args.threads)
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads, median of {args.repeat}")
    t0 = time.perf_counter()
    full = _scene(1)
    half = _scene(2)
    print(f"scenes rendered in {time.perf_counter() - t0:.1f} s")
    # disparities at 1.0-1.6 m: 49-78 px at 1280 wide, twice that at 2560
    _disparity_block("1280 x 1024", half, 96, args.repeat)
    _disparity_block("2560 x 2048", full, 192, args.repeat)
    _capture_block(full, args.repeat)
    load_after = os.getloadavg()
    out = {
        "opencv": cv2.__version__,
        "threads": cv2.getNumThreads(),
        "repeat": args.repeat,
        "cpu_count": os.cpu_count(),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in load_after],
        "target": "compute_disparity 1280 x 1024 with WLS <= 0.6 s on 2 cores",
        **RESULTS,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    print(f"\nload average before {load_before}, after {load_after}; wrote {args.json}")


if __name__ == "__main__":
    main()
