"""Plant masks against known truth."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.examples import render_nir, render_rgb, synthetic_scene
from phenofuse.io.images import encoding_of, read_image
from phenofuse.segment.plant import (
    excess_red,
    first_histogram_minimum,
    histogram_valley,
    linearise_srgb,
    nir_plant_mask,
    rgb_plant_mask,
    rgb_vegetation_mask,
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


def _from_counts(counts: dict[int, int], bins: int = 256) -> np.ndarray:
    """Values whose 256-bin histogram over [0, 1] has exactly these bin counts."""
    centres = (np.arange(bins) + 0.5) / bins
    return np.repeat(centres[list(counts)], list(counts.values()))


def test_valley_pairs_modes_not_every_local_maximum():
    """A noise bump at the bottom of the soil / leaf dip is no mode: the valley is that dip,
    not the deeper one between shaded and sunlit leaves further up. (Pairing consecutive
    local maxima split the dip into two 9 % dips, both under the 10 % depth, and took the
    shaded / sunlit one.)"""
    counts = {i: 300 for i in range(23, 60)}
    counts.update({20: 1000, 21: 700, 19: 700, 22: 400, 18: 400, 17: 200})  # soil
    counts[40] = 330  # the bump (prominence 30 = 9 % of its height)
    counts.update({i: 2000 for i in range(60, 64)})  # shaded leaves
    counts.update({i: 1500 for i in range(64, 80)})  # the shaded / sunlit dip
    counts.update({i: 3000 for i in range(80, 90)})  # sunlit leaves
    t = histogram_valley(_from_counts(counts), 1.0, (0.0, 0.5), smoothing_bins=0.0)
    assert t.method == "valley"
    assert 23 / 256 <= t.value <= 60 / 256  # in the soil / leaf dip, not at 64-80
    from phenofuse.segment.organs import nir_valley  # the BRF masks use the same rule

    assert nir_valley(_from_counts(counts), 1.0, (0.0, 0.5), 256, 0.0, 0.10).value == t.value
    # a unimodal histogram has no valley
    assert histogram_valley(np.random.default_rng(0).normal(0.5, 0.05, 10_000), 1.0, (0, 1)) is None


def test_dark_soil_below_the_thesis_window():
    """Auto-exposed: moist soil at ~12/255 and its valley near 18/255, below the thesis'
    20-60 window, shaded leaves rising through the window. The thesis' first minimum finds
    no minimum there and Otsu splits the leaves; the valley between the modes holds."""
    rng = np.random.default_rng(4)
    fs = 1023.0
    soil = rng.normal(12 / 255 * fs, 6.0, 2_000)
    shade = 18 / 255 * fs + rng.triangular(0, 500, 500, 60_000)
    sun = rng.normal(660, 70, 38_000)
    img = np.clip(np.concatenate([soil, shade, sun]), 0, fs).reshape(250, 400)
    truth = np.concatenate([np.zeros(2_000, bool), np.ones(98_000, bool)]).reshape(250, 400)
    assert first_histogram_minimum(img, fs, (20, 60)).method == "otsu_fallback"
    mask, t = nir_plant_mask(img, fs, (20, 60))
    assert t.method == "first_minimum"  # the step names it after the thesis' rule
    assert 13 / 255 * fs < t.value < 20 / 255 * fs
    assert _iou(mask, truth) > 0.99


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
    """Left RGB image and true plant mask of simulated captures: stem elongation, flowering,
    dough (senescent leaves and ears)."""
    from phenofuse.simulate import simulate_capture

    out = {}
    for bbch in (32.0, 65.0, 85.0):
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
    for bbch in (32.0, 65.0):
        rgb, truth, gains = sim_rgb[bbch]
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


# --------------------------------------------------------------------------------------
# RGB plant mask with senescent tissue (rgb_vegetation_mask)
# --------------------------------------------------------------------------------------

GREEN, YELLOW, SOIL = (60, 160, 40), (200, 180, 30), (150, 110, 80)  # linear DN


def _patches(shares: dict[tuple[int, int, int], float], n: int = 10_000) -> np.ndarray:
    """A 1 x n RGB image made of colour patches in the given shares (noise-free)."""
    rows = [np.tile(c, (round(f * n), 1)) for c, f in shares.items()]
    return np.concatenate(rows)[None].astype(np.uint16)


def test_linearise_srgb_inverts_the_transfer_curve():
    v = np.array([0, 10, 128, 255], np.uint8)
    lin = linearise_srgb(v, 255.0) / 255.0
    # IEC 61966-2-1: 10/255 is on the linear toe (/12.92), 128/255 -> 0.21586
    assert lin == pytest.approx([0.0, 10 / 255 / 12.92, 0.21586, 1.0], abs=2e-5)


def test_yellow_tissue_is_plant_and_soil_colour_is_unresolved():
    img = _patches({GREEN: 0.3, YELLOW: 0.3, SOIL: 0.4})
    vm = rgb_vegetation_mask(img, adaptive=False)
    assert vm.green_share == pytest.approx(0.3) and vm.yellow_share == pytest.approx(0.3)
    assert vm.unresolved_share == pytest.approx(0.4)
    # senescent tissue present and 40 % soil-coloured (> 20 %): soil or ripe straw?
    assert vm.ambiguous
    assert (vm.plant_ratio_low, vm.plant_ratio_high) == pytest.approx((0.6, 1.0))
    # no yellow tissue: the soil-coloured pixels are soil (a vegetative canopy)
    vm = rgb_vegetation_mask(_patches({GREEN: 0.6, SOIL: 0.4}), adaptive=False)
    assert not vm.ambiguous and vm.mask.mean() == pytest.approx(0.6)
    # the thesis' Excess Red alone misses the yellow tissue
    green, _, _ = rgb_plant_mask(img, adaptive=False)
    assert green.mean() == pytest.approx(0.3)


def test_otsu_is_refused_between_green_and_yellow_tissue():
    rng = np.random.default_rng(3)
    img = _patches({GREEN: 0.4, YELLOW: 0.6}).astype(float)
    img = np.clip(img * rng.normal(1, 0.03, img.shape), 1, None)  # two ExR modes
    _, t, how = rgb_plant_mask(img)
    assert how == "otsu"  # a valley, but between two plant tissues
    _, t, how = rgb_plant_mask(img, soil_blue_min=0.15)
    assert how == "fixed" and t == 0.05
    vm = rgb_vegetation_mask(img)
    assert vm.threshold_method == "fixed" and vm.mask.mean() == 1.0 and not vm.ambiguous


@pytest.mark.slow
def test_plant_mask_against_the_simulator_truth(sim_rgb):
    """Green or yellow on the thesis-rig simulator (quarter size), measured plant-ratio
    errors: BBCH 32 +0.014 (raw DN) / +0.027 (gains); BBCH 65 +0.026 (gains; raw: Otsu splits
    sunlit from shaded leaves, 32 % unresolved, refused); BBCH 85 +0.033 (raw) / -0.041
    (gains: pale ears are soil-coloured, shaded soil green-lit). Tolerances: those values +
    0.02 (0.14 kept at BBCH 85 with gains, where the two errors partly cancel).

    The errors above zero are shaded soil taken for plant: lit by light the leaves scattered
    and transmitted, it is green enough for Excess Red (sunlit soil never is). Before the
    canopy's gap fraction was made field-like the image at BBCH 65 held 1.4 % soil and the
    error was -0.001 (tolerance 0.02); it now holds 8.8 % soil, mostly shaded, 39 % of which
    passes, which is the BBCH 32 error (+0.027 there, 2.7 % of the image) at heading.
    """
    expect = {  # bbch: (raw |error|, gains |error|), None = refused
        32.0: (0.045, 0.05),
        65.0: (None, 0.05),
        85.0: (0.055, 0.14),
    }
    for bbch, (rgb, truth, gains) in sim_rgb.items():
        for tol, g in zip(expect[bbch], (None, gains), strict=True):
            vm = rgb_vegetation_mask(rgb, channel_gains=g)
            if tol is None:
                assert vm.ambiguous, bbch
                assert vm.plant_ratio_low < truth.mean() <= vm.plant_ratio_high
                continue
            assert not vm.ambiguous, (bbch, g)
            assert abs(vm.mask.mean() - truth.mean()) < tol, (bbch, g, vm.mask.mean())
            assert _iou(vm.mask, truth) > 0.82, (bbch, g)
    # at BBCH 85 the thesis' green mask alone finds a fraction of the plants
    rgb, truth, gains = sim_rgb[85.0]
    green, _, _ = rgb_plant_mask(rgb, 0.05, gains)
    assert green.mean() < 0.1 < 0.9 < truth.mean()


def _gwhd(shared_data, name: str) -> np.ndarray:
    folder = "gwhd2020_kaggle_sample" if name.endswith(".jpg") else "gwhd2021_sample"
    img = read_image(shared_data / folder / name, "rgb")
    assert encoding_of(img) == "srgb"  # 8-bit JPEG / PNG: sRGB-encoded
    return linearise_srgb(img, 255.0)


UTOKYO = {  # GWHD 2021, ripening (NARO-Tsukuba), mostly plant: evaluation only
    "0b7c6d1dc3d816806c73e334a21ff74e906ea550cd6435e1ae5ada74df04cd26.png": 0.878,
    "0c28d728786fc3ab3788486437edba43474bcf0fcc26eb4c002badf23b18fec1.png": 0.891,
}


@pytest.mark.parametrize("name", sorted(UTOKYO))
def test_ripening_canopy_is_not_taken_for_soil(shared_data, name):
    """The two GWHD 2021 ripening images (held out: the rule was set on GWHD 2020 and the
    simulator): Excess Red alone gave plant_ratio 0.0004 / 0.0013; green or yellow gives
    0.878 / 0.891, most of it yellow tissue (ears, senescent leaves)."""
    folder = "gwhd2021_sample"
    raw = np.asarray(read_image(shared_data / folder / name, "rgb"))
    before, _, how = rgb_plant_mask(raw)
    assert how == "fixed" and before.mean() < 0.002
    vm = rgb_vegetation_mask(_gwhd(shared_data, name))
    assert not vm.ambiguous
    assert vm.mask.mean() == pytest.approx(UTOKYO[name], abs=0.02)
    assert vm.green_share < 0.1 < 0.75 < vm.yellow_share


def test_ripe_straw_the_colour_of_soil_is_refused(shared_data):
    """GWHD 2020 0a97d54ae (awned, ripening): 43 % of the pixels are soil-coloured (ripe
    straw and ears have the chromaticity of the dry soil of 0a73f8a0f): no plant_ratio, its
    bounds instead. 3c1168fe0 (green heads and leaves): no senescent tissue, reported."""
    vm = rgb_vegetation_mask(_gwhd(shared_data, "0a97d54ae.jpg"))
    assert vm.ambiguous and vm.green_share < 0.01
    assert 0.5 < vm.plant_ratio_low < 0.65 and vm.plant_ratio_high == pytest.approx(1.0)
    vm = rgb_vegetation_mask(_gwhd(shared_data, "3c1168fe0.jpg"))
    assert not vm.ambiguous and vm.mask.mean() > 0.75
