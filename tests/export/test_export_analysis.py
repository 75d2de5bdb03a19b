"""The analysis' tables in the exports, on the simulated seasons (tests/conftest.py
``seasons_analysis``: 4 trials x 8 plots, BBCH 30-85, PLSR models, season curves, letters).

The bundle is built from the tables directly (the pure part of ``phenofuse export``): the
results database of the fixture is not kept, only its trait table.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phenofuse.agronomy.campaign import _stats
from phenofuse.agronomy.plsr import predict_from_json
from phenofuse.config import CampaignConfig
from phenofuse.export.brapi import build_documents
from phenofuse.export.bundle import build_bundle
from phenofuse.export.collect import ExportData
from phenofuse.params.agronomy import AnalysisParams


@pytest.fixture(scope="module")
def bundle(seasons_analysis, tmp_path_factory):
    about, inputs, result = seasons_analysis
    cfg = CampaignConfig.model_validate(
        {
            "campaign": {"name": "seasons"},
            "site": {"latitude": about["latitude"], "longitude": 4.746,
                     "timezone": about["timezone"]},
            "paths": {"output": str(tmp_path_factory.mktemp("out"))},
        }
    )  # fmt: skip
    captures = inputs["captures"].assign(kind="canopy", status="ok", qc="")
    # the seasons trials have one plot per treatment: no letters; pair the N treatments two
    # by two (T01+T02 -> N1...) to get a design the letters exist for
    pdt = result.tables["plot_dates"]
    paired = pdt.assign(treatment="N" + ((pdt["treatment"].str[1:].astype(int) + 1) // 2)
                        .astype(str))  # fmt: skip
    letters, _ = _stats(paired, AnalysisParams(), [])
    analysis = {**result.tables, "letters": letters}
    data = ExportData(
        config=cfg,
        traits=inputs["traits"],
        captures=captures,
        plots=inputs["plots"],
        sensors=[],
        run={"run_id": "fixture"},
        analysis=analysis,
        models=result.models,
    )
    return build_bundle(data, "2026-01-01T00:00:00+00:00", "hash"), result


def test_predictions_are_the_saved_models(bundle):
    """``<target>_predicted`` per plot and date is the JSON model applied to that plot-date's
    traits, and follows the measured values where both exist."""
    b, result = bundle
    plot_date = b.tables["plot_date"].set_index(["plot_id", "date"])
    pdt = result.tables["plot_dates"]
    x = pdt.assign(
        f=pdt.trait + "@" + pdt.organ, date=pd.to_datetime(pdt.date).dt.strftime("%Y-%m-%d")
    ).pivot_table(index=["plot_id", "date"], columns="f", values="value")
    assert {"lai", "dry_matter"} <= set(result.models)
    for target, model in result.models.items():
        if target == "yield":
            continue  # season features: per plot (test_yield_predicted_per_plot)
        rows = x[model["features"]].dropna()
        want = np.asarray(predict_from_json(model, rows.reset_index()), float).ravel()
        got = plot_date.loc[rows.index, f"{target}_predicted"].to_numpy(float)
        np.testing.assert_allclose(got, want, rtol=1e-12)
    both = plot_date[["lai_measured", "lai_predicted"]].dropna()
    assert len(both) >= 30
    assert np.corrcoef(both["lai_measured"], both["lai_predicted"])[0, 1] > 0.8


def test_yield_predicted_per_plot(bundle):
    b, result = bundle
    assert "yield" in result.models  # the seasons fixture has yields for 8+ plots
    plot = b.tables["plot"].set_index("plot_id")
    samples = result.tables["yield_samples"].set_index("plot_id")
    model = result.models["yield"]
    want = predict_from_json(model, samples[model["features"]].reset_index())
    got = plot.loc[samples.index, "yield_predicted"].to_numpy(float)
    np.testing.assert_allclose(got, np.asarray(want, float).ravel(), rtol=1e-12)
    assert b.variable("yield_predicted").level == "plot"


def test_season_summaries_and_letters(bundle):
    b, result = bundle
    plot = b.tables["plot"].set_index("plot_id")
    dyn = result.tables["dynamics"]
    fitted = dyn[np.isfinite(dyn["integral_grain_filling"].astype(float))]
    assert len(fitted) > 0
    for r in fitted.itertuples():
        got = plot.at[r.plot_id, f"{r.trait}@{r.organ}:integral_grain_filling"]
        assert got == pytest.approx(r.integral_grain_filling, rel=1e-12)
    v = b.variable("ndvi@plant:integral_grain_filling")
    assert v.level == "plot" and "°C·d" in v.unit and "smoothing spline" in v.method
    letters = b.tables["treatment_date"]
    assert {"trait", "organ", "date", "treatment", "letters"} <= set(letters.columns)
    assert set(letters["treatment"]) == {"N1", "N2", "N3", "N4"}


def test_thermal_time_per_capture(bundle):
    b, result = bundle
    ct = result.tables["capture_times"].set_index("capture_id")
    cap = b.tables["capture"].set_index("capture_id")
    np.testing.assert_allclose(cap.loc[ct.index, "thermal_time"], ct["thermal_time"])
    assert b.variable("thermal_time").unit == "°C·d"


def test_analysis_variables_validate_in_brapi(bundle, brapi_openapi):
    """Predictions (plot and date) and season summaries (plot, no time) as BrAPI observations
    and variables."""
    b, _ = bundle
    docs = build_documents(b)
    kinds = {v.id: v.kind for v in b.variables}
    seen = set()
    for o in docs["observations"]:
        kind = kinds[o["observationVariableDbId"]]
        if kind in seen:
            continue
        seen.add(kind)
        assert brapi_openapi.errors("Observation", o) == [], o
    assert seen == {"image", "analysis", "measured", "predicted", "dynamics"}
    for v in docs["observationvariables"]:
        assert brapi_openapi.errors("ObservationVariable", v) == [], v
    by_id = {v["observationVariableDbId"]: v for v in docs["observationvariables"]}
    assert by_id["lai_predicted"]["trait"]["traitPUI"] == "CO_321:0000184"
