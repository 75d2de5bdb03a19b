"""The campaign analysis as a whole (phenofuse.agronomy.campaign) on a synthetic season.

The season is made so that every answer is known: 2 trials x 3 nitrogen treatments x 3
blocks, 7 dates from March to July, a hidden LAI curve per plot that rises with thermal time
and with nitrogen, image traits that are noisy functions of it (plant ratio by Beer-Lambert,
NDVI saturating, a height), destructive LAI on every date and a yield per plot that follows
the LAI integral. With a 10 % noise on the traits, PLSR must find the LAI again; the highest
nitrogen must get the letter ``a`` on the late dates.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from phenofuse.agronomy.campaign import analyse_tables
from phenofuse.params.agronomy import AnalysisParams

TZ = "Europe/Brussels"
LAT = 50.55
DATES = ["2021-03-20", "2021-04-10", "2021-04-30", "2021-05-15", "2021-05-30", "2021-06-15",
         "2021-07-05"]  # fmt: skip


def _weather() -> pd.DataFrame:
    hours = pd.date_range("2020-10-15", "2021-07-31 23:00", freq="h", tz=TZ)
    doy = hours.day_of_year.to_numpy()
    # a sinusoidal seasonal course (3 °C in January, 19 °C in July) plus a daily cycle
    t = (
        11
        - 8 * np.cos(2 * np.pi * (doy - 15) / 365)
        + 4 * np.sin(2 * np.pi * (hours.hour.to_numpy() - 9) / 24)
    )
    return pd.DataFrame(
        {"time": hours.tz_convert("UTC").strftime("%Y-%m-%dT%H:%M:%S+00:00"),
         "air_temperature_c": np.round(t, 2).astype(str)}
    )  # fmt: skip


@pytest.fixture(scope="module")
def season():
    rng = np.random.default_rng(7)
    plots, traits, captures, refs = [], [], [], []
    cid = 0
    for trial, sowing in (("20-F", "2020-10-20"), ("21-F", "2020-11-05")):
        for treatment, n in (("0-0-0", 0.0), ("60-60-60", 1.0), ("90-60-90", 1.4)):
            for block in range(3):
                plot = f"{trial}-{treatment}-{block}"
                plots.append(dict(plot_id=plot, trial=trial, block=str(block),
                                  treatment=treatment, sowing_date=sowing))  # fmt: skip
                lai_max = 2.0 + 2.5 * n + rng.normal(0, 0.2)
                for k, day in enumerate(DATES):
                    lai = lai_max / (1 + np.exp(-(k - 2.2) * 1.3)) * (1 - 0.12 * max(k - 4, 0))
                    time = pd.Timestamp(f"{day} 12:00", tz=TZ)
                    cid += 1
                    c = f"C{cid:04d}"
                    captures.append(dict(capture_id=c, plot_id=plot, time=time))
                    noise = lambda s: 1 + rng.normal(0, s)  # noqa: E731
                    values = {
                        ("image", "plant_ratio"): (1 - np.exp(-0.42 * lai)) * noise(0.05),
                        ("plant", "ndvi"): (0.3 + 0.6 * (1 - np.exp(-0.8 * lai))) * noise(0.03),
                        ("plant", "height_p95"): (0.1 + 0.18 * min(k, 4) + 0.05 * n) * noise(0.05),
                        ("image", "green_ratio"): (1 - np.exp(-0.4 * lai)) * noise(0.1),
                        ("image", "sun_zenith"): 40.0 + k,  # never a predictor
                    }
                    for (organ, trait), v in values.items():
                        row = dict(capture_id=c, plot_id=plot, time=time, organ=organ)
                        traits.append(dict(row, trait=trait, value=float(v), unit="1", qc=""))
                    refs.append(dict(plot_id=plot, date=pd.Timestamp(day), variable="lai",
                                     value=lai * noise(0.08), unit="m2/m2"))  # fmt: skip
                refs.append(dict(plot_id=plot, date=pd.Timestamp("2021-07-25"),
                                 variable="yield", value=4 + 1.1 * lai_max + rng.normal(0, 0.2),
                                 unit="t/ha"))  # fmt: skip
    return (pd.DataFrame(traits), pd.DataFrame(captures), pd.DataFrame(plots).astype(str),
            _weather(), pd.DataFrame(refs))  # fmt: skip


def _analyse(season, **changes):
    traits, captures, plots, weather, refs = season
    params = AnalysisParams.model_validate(changes)
    return analyse_tables(traits, captures, plots, latitude=LAT, timezone=TZ, weather=weather,
                          references=refs, params=params)  # fmt: skip


#: every image trait but [analysis.models] exclude (the default is the thesis' Table 17 set)
ALL_TRAITS = {"min_samples": 8, "n_splits": 5, "max_components": 3, "features": []}


@pytest.fixture(scope="module")
def result(season):
    return _analyse(season, models=ALL_TRAITS)


def test_every_capture_gets_its_thermal_time(result):
    ct = result.tables["capture_times"].sort_values(["plot_id", "time"])
    assert ct["thermal_time"].notna().all() and ct["pvtu"].notna().all()
    for _, g in ct.groupby("plot_id"):
        assert np.all(np.diff(g["thermal_time"].to_numpy()) > 0)
        assert np.all(g["pvtu"].to_numpy() <= g["thermal_time"].to_numpy())
    # the later-sown trial has less thermal time on the same day
    day = ct[ct.time.dt.strftime("%Y-%m-%d") == DATES[3]]
    early = day[day.plot_id.str.startswith("20-F")]["thermal_time"].mean()
    late = day[day.plot_id.str.startswith("21-F")]["thermal_time"].mean()
    assert early > late + 50


def test_season_curves_are_fitted_for_every_plot(result):
    d = result.tables["dynamics"]
    ndvi = d[(d.trait == "ndvi") & (d.organ == "plant")]
    assert len(ndvi) == 18 and (ndvi["reason"].fillna("") == "").all()
    assert ndvi["max_value"].between(0.3, 1.0).all()


def test_letters_rank_the_nitrogen_treatments(result):
    letters = result.tables["letters"]
    for trial in ("20-F", "21-F"):  # per trial and date, as the thesis' Tables 10-12
        mine = letters[(letters.trait == "ndvi") & (letters.trial == trial)]
        late = mine[mine.date == DATES[4]].set_index("treatment")
        assert late.loc["90-60-90", "letters"].startswith("a")
        assert "a" not in late.loc["0-0-0", "letters"]
    anova = result.tables["anova"]
    ndvi = anova[(anova.trait == "ndvi") & (anova.Source == "treatment")]
    assert len(ndvi) == 2 and (ndvi["p_unc"].astype(float) < 0.001).all()


def test_plsr_finds_the_lai_and_leaves_conditions_out(result):
    models = result.tables["models"].set_index(["target", "scheme"])
    lai = models.loc[("lai", "trial")]
    assert lai["r2"] > 0.8, lai
    assert "sun_zenith@image" not in result.models["lai"]["features"]
    assert set(result.models["lai"]["features"]) >= {"ndvi@plant", "plant_ratio@image"}
    # references absent from the table: a reason per target, not a silent gap
    notes = result.notes
    assert {"dry_matter", "nni"} <= set(notes[notes.analysis == "models"].subject)


def test_default_predictors_are_the_thesis_candidates(season):
    """By default the models use the thesis' Table 17 predictors the run made (here the
    plant and green ratios and the p95 height, not ndvi@plant) and name the others."""
    r = _analyse(season, models={"min_samples": 8, "n_splits": 2, "max_components": 3})
    assert r.models["lai"]["features"] == [
        "plant_ratio@image",
        "green_ratio@image",
        "height_p95@plant",
    ]
    note = r.notes[(r.notes.analysis == "models") & (r.notes.subject == "features")]
    assert "leaf_ratio@image" in note.reason.iloc[0] and "ndvi@plant" not in note.reason.iloc[0]


def test_yield_models_rank_the_predictors(result):
    ym = result.tables["yield_models"]
    single = ym[ym.model == "single"]
    assert len(single) >= 2 and single["r2_cv"].iloc[0] == single["r2_cv"].max()
    assert "yield" in result.models


def test_analysing_twice_gives_identical_tables(season, result):
    again = _analyse(season, models=ALL_TRAITS)
    assert set(again.tables) == set(result.tables)
    for name, table in result.tables.items():
        pd.testing.assert_frame_equal(table, again.tables[name], obj=name)


def test_without_weather_the_reasons_say_so(season):
    traits, captures, plots, _, refs = season
    r = analyse_tables(traits, captures, plots, latitude=LAT, timezone=TZ, references=refs)
    assert "capture_times" not in r.tables and "dynamics" not in r.tables
    reasons = " ".join(r.notes.reason)
    assert "no weather table" in reasons


def test_about_says_what_the_tables_mean(result):
    """The time axis, its unit and the periods travel with the tables."""
    about = result.tables["about"].set_index("key")["value"]
    assert about["time_axis"] in ("pvtu", "thermal_time") and "°C·d" in about["time_unit"]
    assert json.loads(about["periods"]) == {
        "ear_fertility": [412.0, 725.0],
        "grain_filling": [725.0, 1139.0],
    }
    assert about["alpha"] == "0.05"
