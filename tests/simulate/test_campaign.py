"""The campaign writer: data contract, truth files, radiometric chain end to end."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from phenofuse.config import CampaignConfig, PanelConfig, RigConfig
from phenofuse.simulate import simulate_campaign
from phenofuse.simulate.crop import crop_state, tt_from_bbch
from phenofuse.simulate.spectra import band_integral

SENSORS = ["rgb_left", "rgb_right", "ms490", "ms550", "ms680", "ms720", "ms800", "ms900", "thermal"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    # the small preset cut to one date and one capture per plot to keep the test short
    path = simulate_campaign(
        out, preset="small", seed=4, stages_bbch=[65.0], captures_per_plot=1, resolution_scale=0.1
    )
    return path


@pytest.mark.slow
def test_contract_files_load(campaign):
    cfg = CampaignConfig.load(campaign)
    rig = RigConfig.load(cfg.resolve(cfg.paths.rig))
    panel = PanelConfig.load(cfg.resolve(cfg.paths.panel))
    assert list(rig.cameras) == SENSORS and rig.master == "ms800"
    assert rig.stereo.left == "rgb_left" and rig.stereo.right == "rgb_right"
    assert set(panel.targets) == {"black", "dark_grey", "light_grey", "white"}
    caps = pd.read_csv(cfg.resolve(cfg.paths.captures), keep_default_na=False)
    assert list(caps.columns) == [
        "capture_id",
        "plot_id",
        "time",
        "kind",
        *SENSORS,
        *[f"exposure_{s}" for s in SENSORS],
        "ils",
    ]
    assert (caps["kind"] == "panel").sum() == 2 and (caps["kind"] == "canopy").sum() == 2
    assert (caps.loc[caps["kind"] == "panel", "plot_id"] == "").all()
    assert (caps["exposure_thermal"] == "").all()
    assert all(pd.Timestamp(t).tzinfo is not None for t in caps["time"])
    row = caps.iloc[1]
    for s in SENSORS:
        img = tifffile.imread(cfg.resolve(row[s]))
        c = rig.cameras[s]
        assert img.shape[:2] == (c.height, c.width)
        if s == "thermal":
            assert img.dtype == np.float32 and 5 < np.median(img) < 45
        else:
            assert img.dtype == np.uint16 and img.max() <= c.max_dn
    assert tifffile.imread(cfg.resolve(row["rgb_left"])).shape[-1] == 3
    plots = pd.read_csv(cfg.resolve(cfg.paths.plots))
    assert list(plots.columns) == [
        "plot_id",
        "trial",
        "block",
        "treatment",
        "n_tillering",
        "n_stem",
        "n_flag",
        "fungicide",
        "sowing_date",
        "variety",
    ]
    w = pd.read_csv(cfg.resolve(cfg.paths.weather))
    assert list(w.columns) == [
        "time",
        "air_temperature_c",
        "relative_humidity_pct",
        "wind_speed_m_s",
        "sw_direct_w_m2",
        "sw_diffuse_w_m2",
        "precipitation_mm",
    ]
    refs = pd.read_csv(cfg.resolve(cfg.paths.references))
    assert {
        "LAI",
        "dry_matter",
        "n_concentration",
        "n_content",
        "NNI",
        "ear_density",
        "yield",
    } <= set(refs["variable"])


@pytest.mark.slow
def test_truth_files(campaign):
    root = campaign.parent
    caps = pd.read_csv(root / "captures.csv", keep_default_na=False)
    cid = caps.loc[caps["kind"] == "canopy", "capture_id"].iloc[0]
    t = root / "truth" / cid
    depth = tifffile.imread(t / "ms800" / "depth.tif")
    assert depth.dtype == np.float32 and 0.6 < np.nanmedian(depth) < 1.61
    labels = tifffile.imread(t / "ms800" / "labels.tif")
    assert set(np.unique(labels)) <= {0, 1, 2, 3, 4}
    corr = tifffile.imread(t / "correspondence" / "ms900.tif")
    assert corr.shape == (2, *depth.shape)
    summary = json.loads((t / "summary.json").read_text())
    assert 0 < summary["ratio_plant"] <= 1 and summary["height_p95"] > summary["height_p50"]
    ears = json.loads((t / "ears.json").read_text())
    assert len(ears) > 10 and all("top_height_m" in e for e in ears)
    table = pd.read_csv(root / "truth" / "captures.csv")
    assert len(table) == len(caps)


@pytest.mark.slow
def test_panel_correction_recovers_ils_miscalibration(campaign):
    """BRF computed as the BRF stage will (DN / c1 -> Hlens, recorded ILS band integral)
    differs from the truth reflectance on the panel by exactly the date's ILS factor."""
    root = campaign.parent
    rig = RigConfig.load(root / "rig.toml")
    caps = pd.read_csv(root / "captures.csv", keep_default_na=False)
    info = json.loads((root / "truth" / "campaign.json").read_text())
    row = caps[caps["kind"] == "panel"].iloc[0]
    factor = info["ils_miscalibration"][row["time"][:10]]
    ils = pd.read_csv(root / row["ils"])
    cam = rig.cameras["ms800"]
    e_rec = band_integral(ils["wavelength_nm"].values, ils["irradiance_w_m2_nm"].values, 795, 805)
    dn = tifffile.imread(root / row["ms800"]).astype(float)
    truth = tifffile.imread(root / "truth" / row["capture_id"] / "ms800" / "reflectance.tif")
    labels = tifffile.imread(root / "truth" / row["capture_id"] / "ms800" / "labels.tif")
    brf = np.pi * dn / cam.response_coefficients[0] / (e_rec * float(row["exposure_ms800"]))
    sel = (labels == 5) & (dn > 100) & (dn < cam.max_dn)
    ratio = np.median(brf[sel] / truth[sel])
    # ratio = 1 / factor to within the noise of a median over >100 pixels (< 1 %)
    assert abs(ratio * factor - 1) < 0.01
    assert abs(factor - 1) > 1e-4  # there is something to correct


def test_crop_model_responds_to_treatments():
    tt = tt_from_bbch(65)
    low, high = crop_state(tt, (0, 0, 0)), crop_state(tt, (105, 105, 105))
    for k in ("lai", "chlorophyll", "ear_density", "height", "nni", "n_content", "yield_t_ha"):
        assert getattr(high, k) > getattr(low, k), k
    late = tt_from_bbch(80)
    assert (
        crop_state(late, (60, 60, 60), "").lesion_cover
        > crop_state(late, (60, 60, 60), "32-39-65").lesion_cover
    )
    assert crop_state(tt_from_bbch(30), (60, 60, 60)).ear_density == 0


def test_rgb_cameras_can_have_their_own_resolution():
    """The demo renders the RGB pair at half size (ears need <= 1 mm per pixel) and the
    other cameras at quarter size."""
    from phenofuse.simulate.rig import thesis_rig_dict

    rig = thesis_rig_dict(0.25, rgb_scale=0.5)["cameras"]
    assert (rig["rgb_left"]["width"], rig["rgb_right"]["height"]) == (1280, 1024)
    assert (rig["ms800"]["width"], rig["thermal"]["width"]) == (320, 160)
    # same field of view: the focal length scales with the size
    assert rig["rgb_left"]["fx"] == pytest.approx(
        2 * thesis_rig_dict(0.25)["cameras"]["rgb_left"]["fx"]
    )
    assert thesis_rig_dict(0.25, rgb_scale=None) == thesis_rig_dict(0.25)
