"""Organ masks on synthetic BRF scenes with realistic reflectances and known truth."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from phenofuse.qc import codes
from phenofuse.segment.organs import (
    LABEL_EAR,
    LABEL_LEAF,
    MissingBandError,
    OrganParams,
    organ_bands,
    organ_masks,
)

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

#: A MicaSense RedEdge rig (no ~900-nm band), the same materials at its bands. At 717 nm,
#: below the red-edge inflection, wheat leaves (~0.20) are as bright as the loam (~0.21), so
#: a threshold on the wrong band (the red edge taken for the near infrared) finds no plant.
MICASENSE = (475.0, 560.0, 668.0, 717.0, 840.0)
SPECTRA = {
    "thesis": (BANDS, LEAF, DAMAGE, SOIL, EAR),
    "micasense": (
        MICASENSE,
        np.array([0.04, 0.10, 0.04, 0.20, 0.47]),
        np.array([0.06, 0.11, 0.14, 0.22, 0.37]),
        np.array([0.08, 0.12, 0.16, 0.21, 0.25]),
        np.array([0.06, 0.12, 0.11, 0.24, 0.43]),
    ),
}


@functools.lru_cache(maxsize=6)
def scene(shade_factor: float, seed: int = 0, size: int = 320, rig: str = "thesis"):
    """A canopy scene rendered at 2x and area-averaged (mixed pixels at organ borders).

    Returns the BRF stack (pages at ``SPECTRA[rig][0]``), an RGB image, the ear mask and the
    truth (leaf, ear, sunlit, damage) as bool arrays at the output resolution.
    """
    bands, leaf_brf, damage_brf, soil_brf, ear_brf = SPECTRA[rig]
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
    brf = np.where(leaf[..., None], leaf_brf, soil_brf)
    brf = np.where(damage[..., None], damage_brf, brf)
    brf = np.where(ear[..., None], ear_brf, brf)
    brf = brf * texture * np.where(sunlit, 1.0, shade_factor)[..., None]

    def down(x):
        return cv2.resize(x.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)

    brf = np.dstack([down(brf[..., i]) for i in range(len(bands))])
    brf *= 1.0 + rng.normal(0.0, 0.015, brf.shape).astype(np.float32)  # 1.5 % noise
    # 12-bit RGB from the red, green and blue pages
    rgb = np.clip(brf[..., [2, 1, 0]] * 1500.0, 0, 4095).astype(np.uint16)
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
    assert masks.strong_sun_rule and "strong_sun_rule_partial:no_rgb" in codes(masks.qc)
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
    with pytest.raises(MissingBandError, match="needs a near-infrared band"):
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


# ------------------------------------------------------------ bands by spectral role
def test_thesis_rig_rules_use_the_thesis_bands():
    """The role defaults pick 800 / 900 / 490 / 680 nm on the thesis rig: the masks equal
    those of the bands set by wavelength (what the defaults were)."""
    assert {r: c.band_nm for r, c in organ_bands(BANDS).items()} == {
        "threshold": 800.0,
        "rescue": 900.0,
        "strong_sun": 490.0,
        "sunlit": 490.0,
        "damage": 680.0,
    }
    brf, rgb, ear_mask, _ = scene(0.4)
    by_role = organ_masks(brf, BANDS, FLAT_SHADE, 0.5, rgb, ear_mask)
    fixed = FLAT_SHADE.model_copy(
        update={
            "nir_band_nm": 800.0,
            "rescue_band_nm": 900.0,
            "blue_band_nm": 490.0,
            "sunlit_band_nm": 490.0,
            "red_band_nm": 680.0,
        }
    )
    by_nm = organ_masks(brf, BANDS, fixed, 0.5, rgb, ear_mask)
    for a, b in ((by_role.labels, by_nm.labels), (by_role.sunlit, by_nm.sunlit)):
        assert np.array_equal(a, b)
    assert np.array_equal(by_role.damage, by_nm.damage)
    assert by_role.nir_threshold == by_nm.nir_threshold and by_role.qc == by_nm.qc == ()


def test_micasense_rig_masks_meet_the_accuracy_bars():
    """Five MicaSense bands, strong sun: the threshold on 840 nm, the blue test and the split
    at 475 nm, NDVI on 840 / 668 nm; the rescue is skipped (no ~900-nm band), with a record."""
    brf, rgb, ear_mask, truth = scene(0.4, rig="micasense")
    masks = organ_masks(brf, MICASENSE, FLAT_SHADE, 0.5, rgb, ear_mask)
    assert masks.bands == {
        "threshold": 840.0,
        "rescue": None,
        "strong_sun": 475.0,
        "sunlit": 475.0,
        "damage": 668.0,
    }
    assert codes(masks.qc) == ["no_band:nir2:rescue"]
    (rescue,) = masks.qc
    assert rescue.severity == "info"
    assert rescue.message.startswith(
        "the dark-leaf rescue needs a second near-infrared band (~900 nm) (880-1000 nm, "
        "preferably 900 nm); this capture's BRF bands are 475, 560, 668, 717, 840 nm"
    )
    assert masks.strong_sun_rule
    plant_truth = truth["leaf"] | truth["ear"]
    assert iou(masks.plant, plant_truth) >= 0.95
    leaves = (masks.labels == LABEL_LEAF) & truth["leaf"]
    assert np.mean(masks.sunlit[leaves] == truth["sunlit"][leaves]) >= 0.90
    assert f1(masks.damage, truth["damage"]) >= 0.8
    # the same scene thresholded on the red edge (717 nm) instead: no usable plant mask, so
    # the bars above hold only if the near infrared is resolved to 840 nm
    wrong = organ_masks(brf, MICASENSE, FLAT_SHADE.model_copy(update={"nir_band_nm": 717.0}))
    assert wrong.bands["threshold"] == 717.0
    assert iou(wrong.plant, plant_truth) < 0.8
    # and NDVI on the green band (560 nm) for red: most healthy leaves read as damaged
    green_red = FLAT_SHADE.model_copy(update={"red_band_nm": 560.0})
    assert (
        f1(organ_masks(brf, MICASENSE, green_red, 0.5, rgb, ear_mask).damage, truth["damage"]) < 0.5
    )


def test_a_rule_without_its_band_is_skipped_and_says_which_role():
    brf, rgb, ear_mask, _ = scene(0.4, rig="micasense")
    no_red = [0, 1, 3, 4]  # 475, 560, 717, 840 nm
    masks = organ_masks(brf[..., no_red], [MICASENSE[i] for i in no_red], FLAT_SHADE, 0.5, rgb)
    assert "no_band:red:damage" in codes(masks.qc)
    assert not masks.damage.any() and masks.bands["damage"] is None
    q = next(q for q in masks.qc if q.code == "no_band:red:damage")
    assert q.message == (
        "the damage NDVI needs a red band (620-700 nm, preferably 680 nm); this capture's BRF "
        "bands are 475, 560, 717, 840 nm: no damage mask, no damage_ratio"
    )
    no_blue = [1, 2, 3, 4]
    masks = organ_masks(brf[..., no_blue], [MICASENSE[i] for i in no_blue], FLAT_SHADE, 0.5)
    assert {"no_band:blue:strong_sun", "no_band:blue:sunlit"} <= set(codes(masks.qc))
    assert masks.bands["sunlit"] == 840.0  # the split falls back to the near infrared
    assert not masks.strong_sun_rule  # neither blue nor RGB: no re-test ran
    # no near-infrared band: no masks, and the error names the role and the bands
    with pytest.raises(MissingBandError) as err:
        organ_masks(brf[..., :3], MICASENSE[:3])
    assert err.value.qc.code == "no_band:nir" and err.value.qc.severity == "error"
    assert err.value.qc.message == (
        "the organ masks' plant / soil threshold needs a near-infrared band (760-880 nm, "
        "preferably 800 nm); this capture's BRF bands are 475, 560, 668 nm: no organ masks"
    )
    # a wavelength set in [organs] that the rig lacks is named by its key
    with pytest.raises(MissingBandError, match=r"within 15 nm of 950 nm; \[organs\] nir_band_nm"):
        organ_masks(brf, MICASENSE, OrganParams(nir_band_nm=950.0))
