"""Stereo matching accuracy on Middlebury pairs with ground truth (thesis Ch. IV §5.1).

Metric: bad-1px / bad-2px = share of evaluated pixels whose disparity is off by more than
1 / 2 px. Evaluated pixels: ground truth known (GT > 0, which excludes the unknown pixels),
and x >= num_disparities (SGBM gives no disparity in the left band where the search range
leaves the image). "Matched" rates count only pixels where SGBM (with its left-right check)
returns a match, with the density reported beside them; "filled" rates count every
evaluated pixel, a gap being an error. The thesis' Matlab SGBM: cones 7.4 %, teddy 9.5 %
bad-1px.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data

from phenofuse.params.stereo import StereoParams
from phenofuse.stereo.disparity import bad_pixel_rate, compute_disparity

# name -> (left, right, ground truth, GT scale, thesis bad-1px %, filled bad-1px bound %)
# Filled bounds: measured 8.7 % (cones) and 10.8 % (teddy) with Yun filling; ~1 point margin
# for OpenCV build differences.
PAIRS = {
    "cones": ("im2.png", "im6.png", "disp2.png", 4.0, 7.4, 10.0),
    "teddy": ("im2.png", "im6.png", "disp2.png", 4.0, 9.5, 12.0),
}

#: Quarter-size Middlebury images have thin structures: a 3-px block (the smallest
#: sensible) matches them best; the wheat default (9 px) is for 1280 x 1024 canopy images.
PARAMS = dict(block_size=3, num_disparities=64, auto_widen=False, fill="yun")


def _evaluate(left, right, gt, num_d):
    params = StereoParams(**{**PARAMS, "num_disparities": num_d})
    res = compute_disparity(left, right, params, bit_depth=8)
    cols = np.arange(gt.shape[1])[None, :]
    region = np.broadcast_to(cols >= num_d, gt.shape) & (gt > 0)
    matched = region & np.isfinite(res.raw)
    return {
        "matched_bad1": bad_pixel_rate(res.raw, gt, 1.0, matched),
        "matched_bad2": bad_pixel_rate(res.raw, gt, 2.0, matched),
        "density": 100.0 * matched.sum() / region.sum(),
        "filled_bad1": bad_pixel_rate(res.disparity, gt, 1.0, region),
        "filled_bad2": bad_pixel_rate(res.disparity, gt, 2.0, region),
    }


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_middlebury_bad_pixels_within_thesis_figures(shared_data, name):
    fl, fr, fg, scale, thesis, filled_bound = PAIRS[name]
    folder = shared_data / "middlebury_stereo" / name
    left = cv2.imread(str(folder / fl), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / fr), cv2.IMREAD_GRAYSCALE)
    gt = cv2.imread(str(folder / fg), cv2.IMREAD_GRAYSCALE).astype(np.float32) / scale
    m = _evaluate(left, right, gt, 64)
    print(name, {k: round(v, 2) for k, v in m.items()})
    # measured: cones 5.9 % / teddy 7.5 % bad-1px on 96 % of the pixels
    assert m["matched_bad1"] <= thesis
    assert m["matched_bad2"] < m["matched_bad1"]
    assert m["density"] >= 95.0
    assert m["filled_bad1"] <= filled_bound


def test_motorcycle_bad_pixels():
    left, right, gt = skimage.data.stereo_motorcycle()
    gt = np.where(np.isfinite(gt), gt, 0.0).astype(np.float32)  # unknown pixels are inf
    g = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (left, right)]
    m = _evaluate(g[0], g[1], gt, 80)  # GT disparities reach 60 px
    print("motorcycle", {k: round(v, 2) for k, v in m.items()})
    # measured 7.8 % bad-1px matched, 11.9 % filled; held to the thesis' teddy figure
    assert m["matched_bad1"] <= 9.5
    assert m["density"] >= 93.0
    assert m["filled_bad1"] <= 13.5
