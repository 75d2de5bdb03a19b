"""Pure table transforms of the report, on hand-made frames with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd

from phenofuse.report import tables as T


def _qc(rows):
    return pd.DataFrame(rows, columns=["capture_id", "step", "reason", "message", "severity"])


def test_qc_summary_errors_first_and_counts_distinct_captures():
    qc = _qc(
        [
            ("C1", "brf", "panel_correction_missing", "no panel", "warning"),
            ("C2", "brf", "panel_correction_missing", "no panel", "warning"),
            ("C3", "brf", "panel_correction_missing", "no panel", "warning"),
            ("C2", "brf", "unreadable:ms800", "C2_ms800.tif: not a TIFF", "error"),
            ("C2", "plant", "unreadable:ms800", "C2: fell back to ExR", "warning"),
            # the same capture twice with one reason counts once
            ("C1", "organs", "no_red_band:damage", "first", "warning"),
            ("C1", "organs", "no_red_band:damage", "second", "warning"),
            ("", "manifest", "bad_time", "line 4: no time", "error"),
        ]
    )
    s = T.qc_summary(qc)
    assert list(s["severity"]) == ["error", "error", "warning", "warning", "warning"]
    assert set(s.loc[s["severity"] == "error", "reason"]) == {"unreadable:ms800", "bad_time"}
    top_warning = s[s["severity"] == "warning"].iloc[0]
    assert top_warning["reason"] == "panel_correction_missing"
    assert top_warning["n_captures"] == 3 and top_warning["example_capture"] == "C1"
    red = s[s["reason"] == "no_red_band:damage"].iloc[0]
    assert red["n_captures"] == 1 and red["example_message"] == "first"
    # one reason met at two steps gives two rows (the step tells where to look)
    assert sorted(s.loc[s["reason"] == "unreadable:ms800", "step"]) == ["brf", "plant"]
    assert T.qc_summary(qc.iloc[:0]).empty


def test_problem_captures_and_rejected_rows():
    captures = pd.DataFrame(
        {
            "capture_id": ["C1", "C2", "C3"],
            "plot_id": ["P1", "P2", "P1"],
            "time": pd.to_datetime(["2021-05-04T11:00Z"] * 3),
            "status": ["ok", "partial", "failed"],
        }
    )
    qc = _qc(
        [
            ("C2", "brf", "unreadable:ms800", "m", "error"),
            ("C2", "traits", "needs:brf", "m", "warning"),
            ("C3", "plant", "missing:ms800", "m", "error"),
            ("row7", "manifest", "bad_time", "m", "error"),
        ]
    )
    p = T.problem_captures(captures, qc)
    assert list(p["capture_id"]) == ["C3", "C2", "row7"]
    assert list(p["status"]) == ["failed", "partial", "rejected"]
    assert p.iloc[1]["errors"] == "unreadable:ms800" and p.iloc[1]["warnings"] == "needs:brf"
    assert T.status_counts(captures) == {"ok": 1, "partial": 1, "failed": 1, "nothing_to_do": 0}


def _traits(values, trait="plant_ratio", organ="image", unit="fraction", qc=None, method="m"):
    n = len(values)
    return pd.DataFrame(
        {
            "capture_id": [f"C{i}" for i in range(n)],
            "plot_id": [f"P{i % 2 + 1}" for i in range(n)],
            "time": pd.to_datetime(["2021-05-04T11:00Z"] * n),
            "organ": organ,
            "trait": trait,
            "value": values,
            "unit": unit,
            "qc": qc if qc is not None else [""] * n,
            "method": method,
            "step": "plant",
        }
    )


def test_trait_overview_matches_numpy_and_counts_missing_and_flagged():
    rng = np.random.default_rng(3)
    v = rng.uniform(0.1, 0.9, 41)
    a = _traits(list(v) + [np.nan, np.nan], qc=[""] * 40 + ["x"] * 3)
    a.loc[:9, "method"] = "fallback"  # 10 of 43 with another method
    b = _traits([1.5, 2.5], trait="height_p95", organ="plant", unit="m")
    c = _traits([30.0], trait="sun_zenith", unit="deg")
    o = T.trait_overview(pd.concat([c, b, a], ignore_index=True))
    assert list(o["trait"]) == ["plant_ratio", "height_p95", "sun_zenith"]  # key order
    r = o.iloc[0]
    assert r["n"] == 41 and r["n_missing"] == 2 and r["n_flagged"] == 3
    # pandas' and numpy's default quantiles are both linear interpolation: exact match
    q25, med, q75 = np.quantile(v, [0.25, 0.5, 0.75])
    assert np.isclose(r["median"], med) and np.isclose(r["q25"], q25)
    assert np.isclose(r["iqr"], q75 - q25)
    assert r["method"] == "m" and r["methods"] == ["m", "fallback"]
    assert o.iloc[1]["median"] == 2.0 and o.iloc[1]["unit"] == "m"


def test_treatment_series_uses_site_calendar_days_and_treatments():
    t = _traits([0.2, 0.4, 0.6, 0.8])
    # 23:30 UTC on 4 May is 01:30 on 5 May in Brussels (CEST, UTC+2)
    t["time"] = pd.to_datetime(
        ["2021-05-04T10:00Z", "2021-05-04T23:30Z", "2021-05-04T10:00Z", "2021-05-04T23:30Z"]
    )
    t["plot_id"] = ["P1", "P1", "P2", "P3"]
    plots = pd.DataFrame({"plot_id": ["P1", "P2"], "treatment": ["N0", "N1"]})
    s = T.treatment_series(t, plots, "Europe/Brussels")
    got = {(r.treatment, str(r.date.date())): (r.median, r.n) for r in s.itertuples()}
    assert got == {
        ("N0", "2021-05-04"): (0.2, 1),
        ("N0", "2021-05-05"): (0.4, 1),
        ("N1", "2021-05-04"): (0.6, 1),
        (T.NO_TREATMENT, "2021-05-05"): (0.8, 1),  # P3 is not in plots.csv
    }
    utc = T.treatment_series(t, plots, "UTC")
    assert set(utc["date"].dt.day) == {4}
    # no plots.csv at all: one group
    assert set(T.treatment_series(t, pd.DataFrame(), "UTC")["treatment"]) == {T.NO_TREATMENT}


def test_figure_traits_skip_conditions_and_all_nan_traits():
    t = pd.concat(
        [
            _traits([0.5], trait="brf_800"),
            _traits([0.5], trait="brf_550"),
            _traits([0.5], trait="ndvi"),
            _traits([np.nan], trait="temperature", unit="degC"),
            _traits([30.0], trait="sun_zenith"),
            _traits([0.3], trait="plant_ratio"),
            _traits([2.0], trait="zz_custom"),
        ]
    )
    assert T.figure_traits(t) == ["plant_ratio", "ndvi", "brf_550", "brf_800", "zz_custom"]
    assert T.figure_traits(t.iloc[:0]) == []


def test_gallery_selection_problems_first_then_spread():
    n = 30
    captures = pd.DataFrame(
        {
            "capture_id": [f"C{i:02d}" for i in range(n)],
            "time": pd.date_range("2021-05-01", periods=n, freq="D", tz="UTC"),
            "kind": ["panel"] * 2 + ["canopy"] * (n - 2),
            "status": ["ok"] * n,
        }
    )
    captures.loc[[20, 5], "status"] = ["failed", "partial"]
    sel = T.gallery_selection(captures, 12)
    assert len(sel) == 12 and sel[:2] == ["C05", "C20"]
    assert "C00" not in sel and "C01" not in sel  # panels left out
    rest = sel[2:]
    assert rest == sorted(rest) and rest[0] == "C02" and rest[-1] >= "C25"  # spread over time
    assert T.gallery_selection(captures.iloc[:0]) == []
