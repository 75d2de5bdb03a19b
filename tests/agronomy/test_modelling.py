"""Matching the destructive references to the image dates (agronomy.modelling)."""

from __future__ import annotations

import pandas as pd

from phenofuse.agronomy.modelling import match_references


def _plot_dates() -> pd.DataFrame:
    rows = []
    for plot, dates in {
        "P1": ["2020-05-01", "2020-05-05", "2020-06-01"],
        "P2": ["2020-05-03"],
    }.items():
        for i, d in enumerate(dates):
            for trait, v in (("plant_ratio", 0.1 * (i + 1)), ("ndvi", 0.5 + 0.1 * i)):
                rows.append(dict(plot_id=plot, date=pd.Timestamp(d), organ="image", trait=trait,
                                 value=v + (plot == "P2")))  # fmt: skip
    return pd.DataFrame(rows)


def test_each_reference_takes_its_plots_nearest_image_date():
    refs = pd.DataFrame(
        {
            "plot_id": ["P1", "P1", "P1", "P2", "P3"],
            "date": ["2020-05-03", "2020-05-04", "2020-05-20", "2020-05-10", "2020-05-01"],
            "variable": ["lai", "lai", "lai", "dry_matter", "lai"],
            "value": [1.0, 2.0, 3.0, 4.0, 5.0],
            "unit": "",
        }
    )
    m = match_references(_plot_dates(), refs, max_days_apart=7)
    # 05-03: 05-01 and 05-05 equally near -> the earlier; 05-04 -> 05-05; 05-20: 12 days from
    # 06-01 and 19 from 05-05 -> left out; P2 05-10 is 7 days from 05-03; P3 has no images
    assert list(m["reference"]) == [1.0, 2.0, 4.0]
    assert [str(d.date()) for d in m["image_date"]] == ["2020-05-01", "2020-05-05", "2020-05-03"]
    assert list(m["days_apart"]) == [2, 1, 7]
    assert list(m["plant_ratio@image"]) == [0.1, 0.2, 1.1]
    assert list(m["variable"]) == ["lai", "lai", "dry_matter"]
    assert (m["date"].dt.strftime("%m-%d") == ["05-03", "05-04", "05-10"]).all()


def test_no_reference_close_enough_gives_an_empty_table():
    refs = pd.DataFrame(
        {"plot_id": ["P2"], "date": ["2021-01-01"], "variable": ["lai"], "value": [1.0], "unit": ""}
    )
    assert match_references(_plot_dates(), refs, max_days_apart=3).empty
