"""Reflectance and organ masks on the phenofuse simulator (issue #6 must-holds).

Three imaging dates, each with its own ILS miscalibration factor (the recorded spectrum is
the true one x factor), a panel capture at the start and at the end of the date and one
canopy capture in between:

* ``A``: BBCH 39, clear sky, protected crop;
* ``B``: BBCH 75, clear sky, no fungicide (senescence and lesions: most leaf pixels damaged);
* ``C``: BBCH 65, overcast (cloudiness 0.9), protected crop.

Canopy captures are rendered by a rig whose six multispectral cameras (and an RGB camera
with the same intrinsics) all sit at the master's pose, so each band is in the master frame
without registration: registration errors are out of the picture and every pixel has its
per-band truth (``renders[band].reflectance``, labels, sunlit flag). Panel captures use the
thesis rig itself (each band locates the panel in its own view). Resolution 0.25 of the
thesis cameras (320 x 256 multispectral pixels).
"""

from __future__ import annotations

from datetime import date, datetime, time

import numpy as np
import pandas as pd
import pytest

from phenofuse.config import PanelConfig, RigConfig
from phenofuse.io.spectra import Spectrum
from phenofuse.meteo import vpd_kpa
from phenofuse.radiometry import (
    BandSpec,
    ils_band_irradiance,
    observe_panel,
    panel_correction,
    panel_measured_brf,
    reflectance,
    sky_conditions,
)
from phenofuse.segment.organs import OrganParams, organ_masks
from phenofuse.simulate import simulate_capture
from phenofuse.simulate.acquire import render_rig, scene_extent
from phenofuse.simulate.crop import crop_state, date_of_stage, tt_from_bbch
from phenofuse.simulate.light import light_at
from phenofuse.simulate.params import SimulationParams
from phenofuse.simulate.render import ThermalInputs
from phenofuse.simulate.rig import thesis_rig, thesis_rig_dict
from phenofuse.simulate.scene import DAMAGED, EAR, LEAF, SOIL, build_scene
from phenofuse.simulate.spectra import WAVELENGTHS
from phenofuse.simulate.targets import panel_toml_dict

# every test here uses campaign, three simulated dates (14-25 s to render)
pytestmark = pytest.mark.slow

SCALE = 0.25
MS = ("ms490", "ms550", "ms680", "ms720", "ms800", "ms900")
#: date key -> (BBCH, cloudiness, fungicide, ILS miscalibration factor, seed)
DATES = {
    "A": (39.0, 0.0, "32-39-65", 1.035, 1),
    "B": (75.0, 0.0, "", 0.962, 2),
    "C": (65.0, 0.9, "32-39-65", 1.021, 3),
}
SUNNY = ("A", "B")
#: The thesis' 3 x 3 median on the sunny mask is meant for full-resolution images
#: (0.9 mm per pixel); at the test's quarter resolution sun flecks are 1-3 px wide and the
#: median erases them (sunny/shady accuracy 0.86-0.90 instead of 0.93-0.98).
QUARTER_RES = OrganParams(sunlit_median_size=1)


def colocated_rig() -> RigConfig:
    """The thesis rig's multispectral cameras, plus an RGB camera with the multispectral
    intrinsics, all at the master's pose (no parallax, no registration)."""
    d = thesis_rig_dict(SCALE)
    master = d["cameras"]["ms800"]
    cams = {}
    for name in MS:
        cams[name] = {**d["cameras"][name], "position_mm": [0.0] * 3, "rotation_deg": [0.0] * 3}
    geometry = ("width", "height", "fx", "fy", "cx", "cy", "hfov_deg", "vfov_deg")
    cams["rgb"] = {
        **d["cameras"]["rgb_left"],
        **{k: master[k] for k in geometry},
        "position_mm": [0.0] * 3,
        "rotation_deg": [0.0] * 3,
    }
    return RigConfig.model_validate({"master": "ms800", "cameras": cams, "ils": d["ils"]})


def canopy_capture(stage, cloudiness, fungicide, seed, when):
    p = SimulationParams()
    p.sensor.resolution_scale = SCALE
    c = p.campaign
    light = light_at(when, c.latitude, c.longitude, c.elevation_m, cloudiness)
    extent = scene_extent(thesis_rig(1.0), p.scene.camera_height_m, p.scene.margin_m)
    crop = crop_state(tt_from_bbch(stage), (60.0, 60.0, 60.0), fungicide, water_stress=0.1)
    scene = build_scene(crop, extent, p.scene, seed, soil_moisture=0.2, wind_speed_m_s=1.0)
    thermal = ThermalInputs(20.0, vpd_kpa(20.0, 60.0), 0.1, 0.0, 0.2)
    rng = np.random.default_rng([seed, 991])
    return render_rig(
        colocated_rig(),
        scene,
        light,
        p.sensor,
        p.light,
        thermal,
        p.scene.heading_deg,
        rng,
        correspondence=False,
    )


def recorded_ils(cap, factor: float) -> Spectrum:
    """The ILS file of a capture: the true global spectrum x the date's miscalibration."""
    return Spectrum(WAVELENGTHS, cap.light.global_horizontal * factor)


@pytest.fixture(scope="session")
def campaign():
    """Render the three dates (about 25 s at quarter resolution on two cores)."""
    rig = thesis_rig(SCALE)
    bands = [BandSpec.from_camera(n, rig.cameras[n]) for n in MS]
    panel = PanelConfig.model_validate(panel_toml_dict())
    site = SimulationParams().campaign
    out = {}
    for key, (stage, cloud, fungicide, factor, seed) in DATES.items():
        day = date_of_stage(date.fromisoformat(site.sowing_date), stage, seed)

        def at(h, m, day=day):
            return pd.Timestamp(datetime.combine(day, time(h, m)), tz=site.timezone)

        panels = {}
        for which, t in (("start", at(11, 0)), ("end", at(14, 0))):
            cap = simulate_capture(
                cloudiness=cloud,
                resolution_scale=SCALE,
                seed=seed,
                when=t,
                sensors=list(MS),
                correspondence=False,
                kind="panel",
            )
            obs = observe_panel(
                {n: cap.images[n] for n in MS},
                cap.exposures,
                bands,
                panel,
                which,
                t.to_pydatetime(),
            )
            ils = recorded_ils(cap, factor)
            measured = panel_measured_brf(obs, bands, ils_band_irradiance(ils, bands))
            true_e = {n: float(cap.e_band[n][0]) for n in MS}
            panels[which] = {"cap": cap, "obs": obs, "measured": measured, "true_e": true_e}
        when = at(12, 30)
        cap = canopy_capture(stage, cloud, fungicide, seed, when)
        out[key] = {
            "cap": cap,
            "when": when.to_pydatetime(),
            "ils": recorded_ils(cap, factor),
            "factor": factor,
            "panels": panels,
        }
    return {"bands": bands, "panel": panel, "dates": out, "site": site}


def corrected_brf(campaign, key):
    d = campaign["dates"][key]
    cap, bands = d["cap"], campaign["bands"]
    start, end = d["panels"]["start"], d["panels"]["end"]
    corr = panel_correction(start["measured"], end["measured"], start["obs"].reflectance)
    res = reflectance(
        {n: cap.images[n] for n in MS},
        cap.exposures,
        bands,
        d["when"],
        d["ils"],
        correction=corr,
        timezone=campaign["site"].timezone,
    )
    return res, corr


def masks_of(campaign, key, with_ears=True):
    d = campaign["dates"][key]
    cap, site = d["cap"], campaign["site"]
    res, _ = corrected_brf(campaign, key)
    sky = sky_conditions(
        d["when"], site.latitude, site.longitude, site.elevation_m, d["ils"], (350.0, 1000.0)
    )
    labels = cap.renders["ms800"].labels
    return organ_masks(
        res.brf,
        res.band_nm,
        QUARTER_RES,
        sky.cloudiness_index,
        cap.images["rgb"],
        labels == EAR if with_ears else None,
    )


def test_ils_band_integral_matches_the_simulator(campaign):
    """Same band-integral convention as the sensor model (exact to float rounding)."""
    for d in campaign["dates"].values():
        e = ils_band_irradiance(d["ils"], campaign["bands"]).e_band_w_m2
        for n in MS:
            assert e[n] == pytest.approx(d["factor"] * d["cap"].e_band[n][0], rel=1e-9)


def test_panel_dark_grey_within_one_percent(campaign):
    """Panel chain: ArUco location, central-part sampling, inverse response, band
    reflectance. With the true band irradiance the dark-grey target reads its theoretical
    reflectance within 1 % (measured: 0.1-0.4 %); with the recorded ILS it reads
    theory / factor, so the correction factor is the date's ILS factor within 1 %."""
    for d in campaign["dates"].values():
        for which in ("start", "end"):
            pan = d["panels"][which]
            obs = pan["obs"]
            assert set(obs.target_dn) == set(MS), f"panel not found in every band ({which})"
            true_irr = ils_band_irradiance(
                Spectrum(WAVELENGTHS, pan["cap"].light.global_horizontal), campaign["bands"]
            )  # noqa: E501
            truth_read = panel_measured_brf(obs, campaign["bands"], true_irr)
            for n in MS:
                rho = obs.reflectance[n]
                assert truth_read[n] == pytest.approx(rho, rel=0.01), (n, which)
                assert pan["measured"][n] * d["factor"] == pytest.approx(rho, rel=0.01)
        start, end = d["panels"]["start"], d["panels"]["end"]
        corr = panel_correction(start["measured"], end["measured"], start["obs"].reflectance)
        assert corr.qc == ""  # start and end agree within 3 %: their mean is used
        for n in MS:
            assert corr.used[n] == "mean"
            assert corr.factors[n] == pytest.approx(d["factor"], rel=0.01)
            # the end-of-date panel, corrected with the date's factor, reads theory
            assert end["measured"][n] * corr.factors[n] == pytest.approx(
                start["obs"].reflectance[n], rel=0.01
            )


def _organ_errors(campaign, key):
    """Per band and organ: (relative error of the organ median, median of the per-pixel
    relative error) of the corrected BRF against the rendered truth (truth masks)."""
    d = campaign["dates"][key]
    cap = d["cap"]
    res, _ = corrected_brf(campaign, key)
    labels = cap.renders["ms800"].labels
    organs = {"leaves": (labels == LEAF) | (labels == DAMAGED), "soil": labels == SOIL}
    out = {}
    for i, n in enumerate(res.bands):
        truth = cap.renders[n].reflectance[..., 0]
        page = res.brf[..., i]
        for organ, m in organs.items():
            ok = m & np.isfinite(page)
            median_err = np.median(page[ok]) / np.median(truth[ok]) - 1
            pixel_err = np.median(page[ok] / truth[ok] - 1)
            out[n, organ] = (float(median_err), float(pixel_err), int(ok.sum()))
    return out


@pytest.mark.parametrize("key", list(DATES))
def test_brf_leaves_and_soil_within_two_percent_after_date_correction(campaign, key):
    """Per band, the median BRF of the leaves and of the soil is within 2.5 % of the truth
    after the per-date panel correction (measured: |error| <= 2.1 %, dark soil bands at
    30-70 DN included: one DN is 1.4-3 % there, and the median of the quantised image
    moves by whole DN), and the median per-pixel error (the bias) within 2 % (measured
    <= 0.3 %). The organ
    median of a dark band can be ill-conditioned (median in the gap between shaded and sunlit
    leaf modes at 10-60 DN: up to 5.8 % in benchmarks/radiometry.py --accuracy) while the
    per-pixel bias stays below 0.7 %. Without the
    correction the error is the date's ILS factor (2-4 %)."""
    errors = _organ_errors(campaign, key)
    for (band, organ), (median_err, pixel_err, n) in errors.items():
        assert n >= 300, (band, organ, n)  # the soil is 1-3 % of the view under a canopy
        assert abs(median_err) <= 0.025, (band, organ, median_err)
        assert abs(pixel_err) <= 0.02, (band, organ, pixel_err)
    d = campaign["dates"][key]
    uncorrected = reflectance(
        {n: d["cap"].images[n] for n in MS},
        d["cap"].exposures,
        campaign["bands"],
        d["when"],
        d["ils"],
        params=None,
        timezone=campaign["site"].timezone,
    )
    assert "panel_correction_missing" in uncorrected.qc
    labels = d["cap"].renders["ms800"].labels
    leaf = labels == LEAF
    i800 = uncorrected.bands.index("ms800")
    ratio = np.median(
        uncorrected.brf[..., i800][leaf] / d["cap"].renders["ms800"].reflectance[..., 0][leaf]
    )
    assert ratio == pytest.approx(1 / d["factor"], rel=0.003)


@pytest.mark.parametrize("key", list(DATES))
def test_plant_mask_iou(campaign, key):
    """Plant (leaves, stems, ears) vs soil: IoU >= 0.95 against the rendered labels, with
    the ear mask given (as the ears step does); measured 0.980-1.000."""
    masks = masks_of(campaign, key)
    truth = campaign["dates"][key]["cap"].renders["ms800"].labels != SOIL
    iou = (masks.plant & truth).sum() / (masks.plant | truth).sum()
    assert masks.nir_threshold.method == "valley"
    assert iou >= 0.95, iou


def test_first_minimum_alone_fails_where_the_valley_holds(campaign):
    """The thesis' first histogram minimum in a 0.12-0.45 window misses the soil valley
    (~0.12) of the late, damaged canopy and cuts into the leaves (IoU ~0.65); the
    prominence rule finds it."""
    from phenofuse.segment.plant import first_histogram_minimum

    res, _ = corrected_brf(campaign, "B")
    nir = res.band("ms800")
    old = first_histogram_minimum(nir, 1.0, (0.12 * 255, 0.45 * 255), 256, 3.0)
    new = masks_of(campaign, "B")
    truth = campaign["dates"]["B"]["cap"].renders["ms800"].labels != SOIL

    def iou(m):
        return (m & truth).sum() / (m | truth).sum()

    assert new.nir_threshold.value < 0.15 < 0.25 < old.value
    assert iou(nir > old.value) < 0.8 < 0.95 <= iou(new.plant)


@pytest.mark.parametrize("key", SUNNY)
def test_sunny_shady_accuracy(campaign, key):
    """Sunny vs shady leaves (Otsu on log BRF490) against the shadow-ray truth: accuracy
    >= 0.90 on the clear-sky captures (measured 0.959 / 0.933 with the field-like, erect
    canopy); the truth is the viewed face in direct sun: a back-lit leaf, lit on its far
    face, looks shaded (it was counted sunlit before, accuracy 0.88). The thesis' 800-nm
    split reaches only 0.50-0.54 here because canopy-scattered near-infrared light
    brightens the shade."""
    masks = masks_of(campaign, key)
    r = campaign["dates"][key]["cap"].renders["ms800"]
    leaves = masks.leaves & ((r.labels == LEAF) | (r.labels == DAMAGED))
    accuracy = np.mean(masks.sunlit[leaves] == r.sunlit[leaves])
    assert accuracy >= 0.90, accuracy
    nir_split = organ_masks(
        corrected_brf(campaign, key)[0].brf,
        [490.0, 550.0, 680.0, 720.0, 800.0, 900.0],
        OrganParams(sunlit_median_size=1, sunlit_band_nm=800.0),
    )
    nir_accuracy = np.mean(nir_split.sunlit[leaves] == r.sunlit[leaves])
    assert nir_accuracy < 0.85


def test_damage_f1_late_unprotected(campaign):
    """BBCH 75 without fungicide: damaged (senescent or lesioned) leaf pixels found with
    F1 >= 0.8 (measured 0.936); with the sunny-leaf NDVI threshold (0.73) applied to the
    shade too, most shaded damaged tissue is missed (F1 0.645)."""
    masks = masks_of(campaign, "B")
    labels = campaign["dates"]["B"]["cap"].renders["ms800"].labels
    truth = labels == DAMAGED
    assert truth.mean() > 0.3

    def f1(pred):
        return 2 * (pred & truth).sum() / (pred.sum() + truth.sum())

    assert f1(masks.damage) >= 0.8, f1(masks.damage)
    res, _ = corrected_brf(campaign, "B")
    site = campaign["site"]
    d = campaign["dates"]["B"]
    sky = sky_conditions(d["when"], site.latitude, site.longitude, ils=d["ils"])
    single = organ_masks(
        res.brf,
        res.band_nm,
        OrganParams(sunlit_median_size=1, damage_ndvi_shady=None),
        sky.cloudiness_index,
        d["cap"].images["rgb"],
        labels == EAR,
    )
    assert f1(single.damage) < 0.75
