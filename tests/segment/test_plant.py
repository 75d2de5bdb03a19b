"""Plant masks against known truth."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.examples import render_nir, render_rgb, synthetic_scene
from phenofuse.segment.plant import (
    excess_red,
    first_histogram_minimum,
    nir_plant_mask,
    rgb_plant_mask,
)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_first_minimum_lies_between_the_modes():
    rng = np.random.default_rng(0)
    soil = rng.normal(100, 15, 60_000)  # 10-bit DN
    leaf = rng.normal(560, 60, 40_000)
    img = np.clip(np.concatenate([soil, leaf]), 0, 1023).reshape(200, 500)
    t = first_histogram_minimum(img, 1023, (20, 60))
    assert t.method == "first_minimum"
    # the valley of two Gaussians lies well between their means
    assert 150 < t.value < 240


def test_no_minimum_falls_back_to_otsu():
    # soil only: the histogram rises monotonically through the 80-240 DN search window
    img = np.random.default_rng(0).normal(400, 40, (200, 200))
    t = first_histogram_minimum(img, 1023, (20, 60))
    assert t.method == "otsu_fallback"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nir_and_exr_masks_recover_truth(seed):
    rng = np.random.default_rng(seed)
    truth = synthetic_scene((256, 320), cover=0.4, rng=rng)
    nir_mask, _ = nir_plant_mask(render_nir(truth, rng), 1023)
    rgb_mask, _, _ = rgb_plant_mask(render_rgb(truth, rng), 0.05, adaptive=False)
    # noise is small against the soil/leaf contrast: masks are near-perfect
    assert _iou(nir_mask, truth) > 0.99
    assert _iou(rgb_mask, truth) > 0.99


def test_excess_red_values():
    rgb = np.array([[[100, 100, 100], [0, 0, 0], [50, 200, 50]]], dtype=np.uint16)
    exr = excess_red(rgb)
    assert exr[0, 0] == pytest.approx(1.4 / 3 - 1 / 3)
    assert np.isnan(exr[0, 1])
    assert exr[0, 2] == pytest.approx(1.4 * 50 / 300 - 200 / 300)
    assert rgb_plant_mask(rgb, adaptive=False)[0].tolist() == [[False, False, True]]


@pytest.fixture(scope="module")
def sim_rgb():
    """Left RGB image and true plant mask of simulated captures, before and after heading."""
    from phenofuse.simulate import simulate_capture

    out = {}
    for bbch in (32.0, 65.0):
        cap = simulate_capture(
            stage_bbch=bbch, cloudiness=0.0, resolution_scale=0.25, seed=0,
            sensors=["rgb_left"], correspondence=False,
        )  # fmt: skip
        truth = np.isin(cap.renders["rgb_left"].labels, (1, 2, 3, 4))
        out[bbch] = (cap.images["rgb_left"], truth, cap.rig.cameras["rgb_left"].channel_gains)
    return out


@pytest.mark.slow
def test_rgb_mask_on_relative_reflectance_before_and_after_heading(sim_rgb):
    """The thesis' ExR < 0.05 holds on relative reflectance: with the camera's channel gains
    it finds the plants at both stages (measured IoU 0.97 / 0.95, quarter size). On raw
    digital numbers the green channel's larger response lowers soil's ExR below 0.05 (BBCH
    32: most soil taken for plant); the adaptive threshold recovers the vegetative canopy
    (IoU 0.98) but splits sunlit from shaded leaves in the closed canopy (IoU 0.48)."""
    for bbch, (rgb, truth, gains) in sim_rgb.items():
        mask, t, how = rgb_plant_mask(rgb, 0.05, gains)
        assert how == "relative_reflectance" and t == 0.05
        assert _iou(mask, truth) > 0.93, bbch
    rgb, truth, _ = sim_rgb[32.0]
    raw, _, _ = rgb_plant_mask(rgb, 0.05, adaptive=False)
    assert raw.mean() > truth.mean() + 0.1  # soil taken for plant
    adaptive, _, how = rgb_plant_mask(rgb, 0.05)
    assert how == "otsu" and _iou(adaptive, truth) > 0.95
    rgb, truth, _ = sim_rgb[65.0]
    adaptive, _, how = rgb_plant_mask(rgb, 0.05)
    assert how == "otsu" and _iou(adaptive, truth) < 0.7  # why the gains matter
