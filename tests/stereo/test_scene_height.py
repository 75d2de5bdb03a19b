"""Height accuracy on a synthetic textured 3-D scene seen by the thesis pair from 1.6 m.

Ground truth comes from the renderer's ray-plane intersections (``thesis_scene`` fixture):
2560 x 2048 px, HFOV 44.3°, baseline 50 mm, 12-bit, a slightly misaligned right camera with
lens distortion, matched after 2 x 2 binning (docs/methods/stereo.md#binning; the bars:
docs/methods/stereo.md#accuracy-bars).
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.params.stereo import StereoParams
from phenofuse.stereo import synthetic as syn
from phenofuse.stereo.depth import left_points
from phenofuse.stereo.descriptors import leaf_angles
from phenofuse.stereo.measure import stereo_capture
from phenofuse.stereo.rectify import rectify_pair

# every test here uses the 2560 x 2048 thesis_scene render (tests/stereo/conftest.py)
pytestmark = pytest.mark.slow

PLANT_LABELS = [syn.BOX_LOW, syn.BOX_HIGH, syn.SLOPE_30, syn.SLOPE_45]


@pytest.fixture(scope="module")
def yun_result(thesis_scene):
    s = thesis_scene
    plant = np.isin(s["labels"], PLANT_LABELS)
    # a 64-px initial range: the 0.5 m box top (~78 px) forces a widening. Large textured
    # planes: the thesis' 15-px block (the 5-px default follows thin leaves and leaves
    # ~10° of noise tilt on the flat box tops)
    params = StereoParams(
        fill="yun",
        camera_ground_distance_m=s["ground"],
        num_disparities=64,
        block_size=15,
        rectify_alpha=0.0,  # square pixels: alpha 0 crops nothing and keeps the resolution
    )
    return stereo_capture(s["left"], s["right"], s["left_cam"], s["right_cam"], params, plant)


def _height_errors(result, scene):
    plant = np.isin(scene["labels"], PLANT_LABELS)
    truth = scene["ground"] - scene["truth_depth"]
    err = np.abs(result.height - truth)[plant]
    return err[np.isfinite(err)], plant


def test_height_accuracy_with_yun_filling(yun_result, thesis_scene):
    r = yun_result
    err, plant = _height_errors(r, thesis_scene)
    matched = err.size / plant.sum()
    print(
        f"yun: matched {100 * matched:.1f} %, median |dh| {1000 * np.median(err):.2f} mm, "
        f"p95 {1000 * np.percentile(err, 95):.2f} mm, traits {r.traits}, qc {r.qc}"
    )
    assert r.height.dtype == np.float32 and r.height.shape == thesis_scene["labels"].shape
    assert matched >= 0.95
    assert np.median(err) <= 0.01  # bar: <= 1 cm at 1.6 m (measured ~0.4 mm)
    assert np.percentile(err, 95) <= 0.02  # bar: p95 within 2 cm (measured ~3 mm)
    assert r.traits["plausible_height_pct"][0] >= 90.0
    assert r.ground_method == "config" and r.ground_distance_m == pytest.approx(1.6)
    # The highest box top is 0.50 m: it holds more than 5 % of the plant pixels.
    assert r.traits["height_p95"][0] == pytest.approx(0.50, abs=0.01)
    assert r.traits["canopy_distance"][1] == "m"
    # Disparities at 1.0 m (~78 px binned) exceed the default 64-px range: widened.
    assert r.disparity.num_disparities > 64
    assert any(q.startswith("disparity_range_widened") for q in r.qc)
    assert r.disparity.block_size == 15


def test_slope_of_slanted_planes(yun_result, thesis_scene):
    rect = rectify_pair(thesis_scene["left_cam"], thesis_scene["right_cam"], 0.0)
    pts = left_points(yun_result.disparity.disparity, rect, 2)
    labels = thesis_scene["labels"]
    for label, slope in syn.DEMO_SLOPES.items():
        a = leaf_angles(pts, labels == label, 31, 0.6, 4, max_residual_m=0.002)
        print(f"label {label}: true {slope}°, fitted mean {a.mean_deg:.2f}°")
        assert abs(a.mean_deg - slope) <= 5.0  # bar (measured within 2.5°)
        assert a.fractions.sum() == pytest.approx(1.0)


def test_ground_estimated_from_soil_with_exr_mask_and_wls(thesis_scene):
    s = thesis_scene
    params = StereoParams(fill="wls")
    r = stereo_capture(s["left"], s["right"], s["left_cam"], s["right_cam"], params)
    assert r.plant_mask_source == "exr_otsu"  # bimodal ExR histogram: adaptive threshold
    assert r.ground_method == "soil_mode"
    # soil depths are matched within a few mm; the median is robust to the few outliers
    assert r.ground_distance_m == pytest.approx(s["ground"], abs=0.005)
    err, plant = _height_errors(r, s)
    print(
        f"wls+exr: ground {r.ground_distance_m:.4f} m, median |dh| {1000 * np.median(err):.2f} mm"
    )
    assert err.size / plant.sum() >= 0.98  # WLS fills nearly everything
    assert np.median(err) <= 0.01
    assert np.percentile(err, 95) <= 0.02
    assert r.traits["plausible_height_pct"][0] >= 90.0


def test_no_filling_leaves_gaps_that_filling_closes(yun_result, thesis_scene):
    s = thesis_scene
    plant = np.isin(s["labels"], PLANT_LABELS)
    params = StereoParams(
        fill="none", camera_ground_distance_m=s["ground"], block_size=15, rectify_alpha=0.0
    )
    raw = stereo_capture(s["left"], s["right"], s["left_cam"], s["right_cam"], params, plant)
    assert np.isnan(raw.disparity.disparity).sum() > np.isnan(yun_result.disparity.disparity).sum()
    np.testing.assert_array_equal(
        np.isfinite(raw.disparity.raw), np.isfinite(yun_result.disparity.raw)
    )
    assert raw.traits["plausible_height_pct"][0] <= yun_result.traits["plausible_height_pct"][0]


def test_closed_canopy_falls_back_to_the_nominal_ground_distance(thesis_scene):
    """No soil visible (here: every pixel declared plant): the ground is the platform's
    nominal distance when one is configured (flagged), else the deepest depths (flagged)."""
    s = thesis_scene
    closed = np.ones(s["labels"].shape, bool)
    pair = (s["left"], s["right"], s["left_cam"], s["right_cam"])
    r = stereo_capture(*pair, StereoParams(fill="none", ground_fallback_distance_m=1.6), closed)
    assert r.ground_method == "nominal" and r.ground_distance_m == 1.6
    assert "ground_distance:nominal" in r.qc
    r = stereo_capture(*pair, StereoParams(fill="none"), closed)
    assert r.ground_method == "depth_p99" and "ground_distance:depth_p99" in r.qc
    # soil visible: the soil estimate wins over the nominal distance
    r = stereo_capture(*pair[:4], StereoParams(fill="none", ground_fallback_distance_m=1.5))
    assert r.ground_method == "soil_mode"
    assert r.ground_distance_m == pytest.approx(s["ground"], abs=0.005)
