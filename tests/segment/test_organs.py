"""Organ masks on synthetic BRF scenes with realistic reflectances and known truth."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from phenofuse.segment.organs import LABEL_EAR, LABEL_LEAF, OrganParams, organ_masks

BANDS = (490.0, 550.0, 680.0, 720.0, 800.0, 900.0)
# BRF per band (490 ... 900 nm) under direct sun, from typical wheat / loam spectra: leaves
# ~0.45 at 800 nm and ~0.04 at 680 nm, soil 0.1-0.3 at 800 nm and bright in blue / red,
# diseased (brown) leaf tissue with a weak red edge (NDVI ~0.44), ears paler than leaves.
LEAF = np.array([0.04, 0.10, 0.04, 0.30, 0.46, 0.47])
DAMAGE = np.array([0.06, 0.11, 0.14, 0.27, 0.36, 0.37])
SOIL = np.array([0.09, 0.12, 0.16, 0.19, 0.24, 0.26])
EAR = np.array([0.06, 0.12, 0.11, 0.30, 0.42, 0.44])
#: This scene darkens the shade by one factor in every band (no near-infrared-rich light
#: scattered by the canopy, unlike the simulator and real canopies), so one NDVI threshold
#: serves sunny and shady leaves; its 2x area-averaged leaf rims are leaf / soil mixed
#: pixels of low NDVI, removed by a 1-px opening of the damage mask.
FLAT_SHADE = OrganParams(damage_ndvi_shady=None, damage_opening_px=1)


@functools.lru_cache(maxsize=4)
def scene(shade_factor: float, seed: int = 0, size: int = 320):
    """A canopy scene rendered at 2x and area-averaged (mixed pixels at organ borders).

    Returns the BRF stack, an RGB image, the ear mask and the truth (leaf, ear, sunlit,
    damage) as bool arrays at the output resolution.
    """
    rng = np.random.default_rng(seed)
    k = 2
    n = size * k
    leaf = np.zeros((n, n), np.uint8)
    # Elongated leaves 12-22 px wide and 60-180 px long: a 10-20 mm wide wheat leaf seen
    # at ~0.7 mm per pixel (1280 px over ~0.9 m from 1.6 m).
    for _ in range(34):
        c = tuple(int(v) for v in rng.uniform(0, n, 2))
        axes = (int(rng.uniform(30, 90) * k), int(rng.uniform(6, 11) * k))
        cv2.ellipse(leaf, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    ear = np.zeros((n, n), np.uint8)
    for _ in range(8):
        c = tuple(int(v) for v in rng.uniform(0, n, 2))
        cv2.ellipse(ear, c, (int(30 * k), int(8 * k)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
    leaf = leaf.astype(bool) & ~ear.astype(bool)
    ear = ear.astype(bool)
    # Sun flecks: a smooth random field, half of the scene in direct sun.
    field = gaussian_filter(rng.normal(size=(n, n)), 6 * k)
    sunlit = field > np.median(field)
    # Damage spots on the leaves.
    spots = gaussian_filter(rng.normal(size=(n, n)), 3 * k)
    damage = leaf & (spots > np.percentile(spots, 90))

    texture = np.exp(rng.normal(0.0, 0.07, (n, n, 1)))  # 7 % surface texture
    brf = np.where(leaf[..., None], LEAF, SOIL)
    brf = np.where(damage[..., None], DAMAGE, brf)
    brf = np.where(ear[..., None], EAR, brf)
    brf = brf * texture * np.where(sunlit, 1.0, shade_factor)[..., None]

    def down(x):
        return cv2.resize(x.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)

    brf = np.dstack([down(brf[..., i]) for i in range(6)])
    brf *= 1.0 + rng.normal(0.0, 0.015, brf.shape).astype(np.float32)  # 1.5 % noise
    rgb = np.clip(brf[..., [2, 1, 0]] * 1500.0, 0, 4095).astype(np.uint16)  # 12-bit RGB
    truth = {
        "leaf": down(leaf) > 0.5,
        "ear": down(ear) > 0.5,
        "sunlit": down(sunlit) > 0.5,
        "damage": down(damage) > 0.5,
    }
    return brf.astype(np.float32), rgb, truth["ear"], truth


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def f1(pred, truth):
    tp = (pred & truth).sum()
    return 2 * tp / (pred.sum() + truth.sum())


def test_strong_sun_masks_meet_accuracy_bars():
    # Strong direct sun (CT = 0.5): shaded parts get ~40 % of the light, so shaded leaves
    # (0.18 at 800 nm) overlap sunlit soil (0.22-0.26).
    brf, rgb, ear_mask, truth = scene(0.4)
    masks = organ_masks(brf, BANDS, FLAT_SHADE, cloudiness_index=0.5, rgb=rgb, ear_mask=ear_mask)
    plant_truth = truth["leaf"] | truth["ear"]
    assert masks.strong_sun_rule
    plant_iou = iou(masks.plant, plant_truth)
    assert plant_iou >= 0.95
    assert masks.labels.dtype == np.uint8 and set(np.unique(masks.labels)) <= {0, 1, 2}
    assert np.array_equal(masks.labels == LABEL_EAR, ear_mask)

    leaves = (masks.labels == LABEL_LEAF) & truth["leaf"]
    accuracy = np.mean(masks.sunlit[leaves] == truth["sunlit"][leaves])
    assert accuracy >= 0.90
    assert not np.any(masks.sunlit & (masks.labels != LABEL_LEAF))

    assert f1(masks.damage, truth["damage"]) >= 0.8
    assert not np.any(masks.damage & (masks.labels != LABEL_LEAF))


def test_strong_sun_rule_is_needed():
    """Without the cloudiness index the 800-nm threshold alone keeps sunlit soil as plant."""
    brf, rgb, ear_mask, truth = scene(0.4)
    masks = organ_masks(brf, BANDS, rgb=rgb, ear_mask=ear_mask)
    assert not masks.strong_sun_rule
    assert iou(masks.plant, truth["leaf"] | truth["ear"]) < 0.85


def test_diffuse_light_nir_threshold_alone():
    # Overcast (CT = 0.95): shadows only 10 % darker, the first histogram minimum separates
    # plant / soil (at 15 % the soil mode itself splits and the first minimum
    # falls inside it: a known limit of the first-minimum method).
    brf, rgb, ear_mask, truth = scene(0.9, seed=1)
    masks = organ_masks(brf, BANDS, FLAT_SHADE, cloudiness_index=0.95, ear_mask=ear_mask)
    assert not masks.strong_sun_rule
    assert masks.nir_threshold.method == "valley"
    assert iou(masks.plant, truth["leaf"] | truth["ear"]) >= 0.95
    assert f1(masks.damage, truth["damage"]) >= 0.8


def test_blue_band_alone_when_rgb_missing():
    brf, _, ear_mask, truth = scene(0.4)
    masks = organ_masks(brf, BANDS, cloudiness_index=0.5, ear_mask=ear_mask)
    assert masks.strong_sun_rule and "strong_sun_rule_partial:no_rgb" in masks.qc
    assert iou(masks.plant, truth["leaf"] | truth["ear"]) >= 0.93


def test_without_ear_mask_every_plant_pixel_is_leaf():
    brf, _, _, _ = scene(0.9, seed=1)
    masks = organ_masks(brf, BANDS)
    assert not np.any(masks.labels == LABEL_EAR)
    assert masks.leaves.sum() == masks.plant.sum() > 0


def test_thresholds_are_parameters():
    brf, _, _, _ = scene(0.9, seed=1)
    base = organ_masks(brf, BANDS, FLAT_SHADE)
    strict = organ_masks(brf, BANDS, FLAT_SHADE.model_copy(update={"damage_ndvi": 0.9}))
    assert strict.damage.sum() > base.damage.sum()
    with pytest.raises(ValueError, match="no band within"):
        organ_masks(brf[..., :3], BANDS[:3])


def test_all_combination_drops_shaded_damaged_leaves():
    """'all' (blue and ExR) rejects the brown, shaded damaged leaves that 'any' keeps."""
    brf, rgb, ear_mask, truth = scene(0.4)
    shaded_damage = truth["damage"] & ~truth["sunlit"]
    kept = {}
    for combine in ("any", "all"):
        masks = organ_masks(
            brf,
            BANDS,
            OrganParams(strong_sun_combine=combine),
            cloudiness_index=0.5,
            rgb=rgb,
            ear_mask=ear_mask,
        )
        kept[combine] = masks.plant[shaded_damage].mean()
    assert kept["any"] > 0.9 > 0.5 > kept["all"]


def test_valley_finds_a_small_soil_mode_next_to_a_large_leaf_mode():
    """2 % soil at BRF 0.08 beside 98 % leaves at 0.45: the prominence rule is relative to
    the lower neighbouring peak, so the tiny soil mode still counts; a dip inside the leaf
    mode (two leaf populations 0.35 / 0.55) is deeper in absolute terms but comes later."""
    from phenofuse.segment.organs import nir_valley

    rng = np.random.default_rng(3)
    values = np.concatenate(
        [
            rng.normal(0.08, 0.01, 2_000),
            rng.normal(0.35, 0.04, 49_000),
            rng.normal(0.55, 0.04, 49_000),
        ]
    )
    t = nir_valley(values)
    assert t.method == "valley" and 0.10 < t.value < 0.20
    # unimodal (no soil in view): no valley, the thesis' first minimum / Otsu takes over
    t1 = nir_valley(rng.normal(0.45, 0.05, 50_000))
    assert t1.method in ("first_minimum", "otsu_fallback")
    with pytest.raises(ValueError, match="no finite"):
        nir_valley(np.full(10, np.nan))
