"""Heights of a ripening canopy (BBCH 75-85): the plant mask of the stereo stage takes yellow
tissue as plant, and soil-coloured pixels of a ripe canopy are not used for the ground.

With green tissue alone (Excess Red), a senescent canopy is "soil": the plant mask keeps
2-35 % of the plant pixels, the soil mode falls inside the canopy (1.22-1.27 m for a ground
at 1.60 m) and the heights vanish or halve (p95 0.47-0.49 m for a true 0.85 m). The simulated
seasons lost 25-40 % of their late-season ``height_p95`` that way.

Simulated thesis pair at 1/4 resolution (the ``seasons`` preset's RGB scale), fixed seeds,
the campaign's nominal ground ``ground_fallback_distance_m = 1.6`` as simulated campaigns
write it. Measured p95 errors 1.1-2.0 cm, median 0.5-3.0 cm; the bars (3 cm for p95, 4 cm
for the median) are the full-resolution height bars of docs/stereo.md (p95 within 2 cm)
widened for the 4x coarser disparity.
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.geometry import rig_cameras
from phenofuse.params.stereo import StereoParams
from phenofuse.stereo.measure import stereo_capture

PLANT = (1, 2, 3, 4)
#: (seed, BBCH, cloudiness): ripe in sun; ripening overcast (soil-coloured straw: ambiguous)
CASES = {"bbch85_sunny": (1, 85.0, 0.0), "bbch80_overcast": (2, 80.0, 1.0)}


@pytest.fixture(scope="module", params=sorted(CASES))
def ripe(request):
    from phenofuse.simulate import simulate_capture

    seed, bbch, cloudiness = CASES[request.param]
    cap = simulate_capture(
        stage_bbch=bbch,
        cloudiness=cloudiness,
        resolution_scale=0.25,
        seed=seed,
        sensors=["rgb_left", "rgb_right"],
        correspondence=False,
    )
    r = cap.renders["rgb_left"]
    plant = np.isin(r.labels, PLANT)
    height = cap.scene.camera_height - r.depth
    cams = rig_cameras(cap.rig)
    return {
        "name": request.param,
        "left": cap.images["rgb_left"],
        "right": cap.images["rgb_right"],
        "cams": (cams["rgb_left"], cams["rgb_right"]),
        "gains": cap.rig.cameras["rgb_left"].channel_gains,
        "plant": plant,
        "p95": float(np.percentile(height[plant], 95)),
        "median": float(np.median(height[plant])),
    }


def _run(c, params, left=None, right=None, srgb=False):
    left = c["left"] if left is None else left
    right = c["right"] if right is None else right
    return stereo_capture(left, right, *c["cams"], params, channel_gains=c["gains"], srgb=srgb)


def _iou(mask, truth) -> float:
    return float((mask & truth).sum() / (mask | truth).sum())


def test_yellow_tissue_keeps_the_heights_of_a_ripening_canopy(ripe):
    params = StereoParams(ground_fallback_distance_m=1.6)
    res = _run(ripe, params)
    iou = _iou(res.plant_mask, ripe["plant"])
    p95, median = res.traits["height_p95"][0], res.traits["height_median"][0]
    print(
        f"{ripe['name']}: mask {res.plant_mask_source} IoU {iou:.3f}, ground "
        f"{res.ground_method} {res.ground_distance_m:.3f} m, p95 {p95:.3f} (truth "
        f"{ripe['p95']:.3f}), median {median:.3f} (truth {ripe['median']:.3f}), qc {res.qc}"
    )
    assert res.plant_mask_source == "exr_relative+yellow"
    assert iou >= 0.7  # measured 0.72-0.82: the soil-coloured ripe tissue is the rest
    assert res.ground_distance_m == pytest.approx(1.6, abs=0.01)
    assert p95 == pytest.approx(ripe["p95"], abs=0.03)
    assert median == pytest.approx(ripe["median"], abs=0.04)
    if ripe["name"] == "bbch80_overcast":  # a third of the image soil-coloured
        assert any(q.startswith("soil_colour_ambiguous:") for q in res.qc)
        assert res.ground_method == "nominal"


def test_green_tissue_alone_loses_the_ripening_canopy(ripe):
    """The behaviour before: ``yellow_blue_max = 0`` (green only) is kept as a setting."""
    res = _run(ripe, StereoParams(ground_fallback_distance_m=1.6, yellow_blue_max=0.0))
    assert res.plant_mask_source == "exr_relative"
    assert _iou(res.plant_mask, ripe["plant"]) < 0.4  # measured 0.02-0.36
    assert res.ground_method == "soil_mode" and res.ground_distance_m < 1.4  # in the canopy
    assert res.traits["height_p95"][0] < ripe["p95"] - 0.2


def _srgb8(image: np.ndarray, full_scale: float = 4095.0) -> np.ndarray:
    """12-bit linear -> 8-bit sRGB (a JPEG camera's colour pipeline, without compression)."""
    x = np.clip(image.astype(np.float64) / full_scale, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(255.0 * s).astype(np.uint8)


def test_srgb_images_are_linearised_for_the_mask(ripe):
    """An sRGB-encoded pair gives the same mask as the linear one (the chromaticity
    thresholds hold on linear values) and the same heights within the bar."""
    params = StereoParams(ground_fallback_distance_m=1.6)
    linear = _run(ripe, params)
    res = _run(ripe, params, _srgb8(ripe["left"]), _srgb8(ripe["right"]), srgb=True)
    assert _iou(res.plant_mask, linear.plant_mask) >= 0.98
    assert res.traits["height_p95"][0] == pytest.approx(ripe["p95"], abs=0.03)
