"""The ``seasons`` preset: four trials over two seasons in one campaign folder, with the
destructive references that leave-one-trial-out validation needs."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from phenofuse.simulate import simulate_campaign
from phenofuse.simulate.campaign import campaign_trials, preset_params
from phenofuse.simulate.crop import SAMPLING_CV, critical_n_concentration
from phenofuse.validate import validate_campaign

#: thesis Table 1: trial -> (variety, sowing date)
THESIS_TRIALS = {
    "20-F": ("Mentor", "2019-11-07"),
    "20-FP": ("Vertikal", "2019-11-05"),
    "21-F": ("Mentor", "2020-10-20"),
    "21-FP": ("Vertikal", "2020-10-27"),
}


def test_preset_size_and_design():
    """Full preset (not rendered here): 4 trials x 8 plots, 144 canopy captures."""
    p = preset_params("seasons")
    trials = campaign_trials(p.campaign)
    assert [t.trial for t in trials] == list(THESIS_TRIALS)
    for t in trials:
        assert (t.variety, t.sowing_date) == THESIS_TRIALS[t.trial]
        assert len(t.treatments) == 8
        if t.trial.endswith("-F"):  # Table 3 N levels under full protection
            assert set(t.fungicide) == {"32-39-65"}
            assert [0.0, 0.0, 0.0] in t.treatments and [105.0, 105.0, 105.0] in t.treatments
        else:  # Table 5 N levels, unprotected or fully protected
            assert set(t.fungicide) == {"", "32-39-65"}
            assert {tuple(n) for n in t.treatments} == {
                (40, 40, 40),
                (60, 60, 60),
                (80, 60, 60),
                (100, 80, 80),
            }
    n_canopy = sum(len(t.treatments) * t.blocks * len(t.stages_bbch) for t in trials)
    assert n_canopy == 144 and p.campaign.captures_per_plot == 1
    assert p.sensor.resolution_scale <= 0.15
    # the smaller variant of the tests below
    p.campaign.treatments_per_trial, p.campaign.stages_per_trial = 2, 2
    small = campaign_trials(p.campaign)
    assert small[0].treatments == [[0.0, 0.0, 0.0], [105.0, 105.0, 105.0]]
    assert [t.stages_bbch for t in small] == [[30.0, 85.0]] * 2 + [[30.0, 75.0]] * 2


@pytest.fixture(scope="module")
def seasons(tmp_path_factory):
    out = tmp_path_factory.mktemp("seasons")
    # one treatment per trial, two dates: 8 canopy captures at 1/10 resolution
    return simulate_campaign(
        out,
        preset="seasons",
        seed=2,
        treatments_per_trial=1,
        stages_per_trial=2,
        resolution_scale=0.1,
        panel_captures=False,
        write_correspondence=False,
    )


@pytest.mark.slow
def test_one_folder_for_four_trials(seasons):
    root = seasons.parent
    assert validate_campaign(seasons, check_images=False).ok
    plots = pd.read_csv(root / "plots.csv", keep_default_na=False)
    assert plots["plot_id"].is_unique and list(plots["trial"]) == list(THESIS_TRIALS)
    for _, pl in plots.iterrows():
        assert (pl["variety"], pl["sowing_date"]) == THESIS_TRIALS[pl["trial"]]
    caps = pd.read_csv(root / "captures.csv", keep_default_na=False)
    info = json.loads((root / "truth" / "campaign.json").read_text())
    dates = {t["trial"]: t["dates"] for t in info["trials"]}
    assert len(caps) == 8 and set(caps["kind"]) == {"canopy"}
    trial_of = dict(zip(plots["plot_id"], plots["trial"], strict=True))
    for _, c in caps.iterrows():  # each plot imaged on its own trial's dates
        assert c["time"][:10] in dates[trial_of[c["plot_id"]]]
    assert sorted(caps.groupby("plot_id").size()) == [2, 2, 2, 2]
    # one hourly weather table from the first sowing to the last capture, both seasons
    w = pd.to_datetime(pd.read_csv(root / "weather.csv")["time"], utc=True)
    assert w.min() <= pd.Timestamp("2019-11-05", tz="Europe/Brussels")
    assert w.max().date() >= max(pd.Timestamp(t).date() for t in caps["time"])
    hourly = w[w.dt.minute == 0].sort_values()
    assert hourly.diff().dropna().max() == pd.Timedelta(hours=1)


@pytest.mark.slow
def test_references(seasons):
    root = seasons.parent
    refs = pd.read_csv(root / "references.csv")
    assert list(refs.columns) == ["plot_id", "date", "variable", "value", "unit"]
    info = json.loads((root / "truth" / "campaign.json").read_text())
    plots = pd.read_csv(root / "plots.csv", keep_default_na=False)
    harvest = {t["trial"]: t["harvest_date"] for t in info["trials"]}
    last = {t["trial"]: t["dates"][-1] for t in info["trials"]}
    # yield: once per plot, on its trial's harvest day, after the last imaging date
    y = refs[refs["variable"] == "yield"].set_index("plot_id")
    assert sorted(y.index) == sorted(plots["plot_id"])
    for _, pl in plots.iterrows():
        assert y.loc[pl["plot_id"], "date"] == harvest[pl["trial"]]
        assert harvest[pl["trial"]] > last[pl["trial"]]
    # per plot and imaging date: LAI, DM, %N, N content, NNI; ear density after heading
    crop = pd.read_csv(root / "truth" / "crop.csv")
    wide = refs[refs["variable"] != "yield"].pivot_table(
        index=["plot_id", "date"], columns="variable", values="value"
    )
    assert len(wide) == len(crop) == 8
    truth = crop.set_index(["plot_id", "date"]).loc[wide.index]
    base = ["LAI", "NNI", "dry_matter", "n_concentration", "n_content"]
    assert wide[base].notna().all().all()
    eared = truth["bbch"] >= 51
    assert eared.sum() == 4 and wide.loc[eared.values, "ear_density"].notna().all()
    assert wide.loc[~eared.values, "ear_density"].isna().all()
    # N content and NNI follow from the sample's own %N and dry matter (4-decimal rounding)
    np.testing.assert_allclose(
        wide["n_content"], wide["n_concentration"] * wide["dry_matter"] * 10, rtol=1e-3
    )
    nc = wide["dry_matter"].map(critical_n_concentration)
    np.testing.assert_allclose(wide["NNI"], wide["n_concentration"] / nc, rtol=1e-3)
    # sampling noise around the model: within 4 CV (8 draws per variable)
    for var, key, col in [
        ("LAI", "lai", "lai"),
        ("dry_matter", "dry_matter", "dry_matter"),
        ("n_concentration", "n_concentration", "n_concentration"),
    ]:
        rel = wide[var].values / truth[col].values - 1
        assert np.all(np.abs(rel) < 4 * SAMPLING_CV[key]) and np.any(rel != 0)
