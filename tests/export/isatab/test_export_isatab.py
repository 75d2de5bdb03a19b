"""``phenofuse export --format miappe-isa`` of the demo's trial, parsed and validated by
isatools (the isolated environment of tests/export/isatab/conftest.py), and checked for every
mandatory MIAPPE v1.1 field."""

from __future__ import annotations

import duckdb
import numpy as np
import pandas as pd
import pytest

from phenofuse.export import export_campaign


@pytest.fixture(scope="module")
def isa(demo_campaign, tmp_path_factory):
    return export_campaign(demo_campaign, "miappe-isa", tmp_path_factory.mktemp("isa") / "isa")


def test_isatools_validates_the_export(isa, isatab_tools):
    report = isatab_tools.validate(isa.folder)
    assert report["validation_finished"], report
    assert report["errors"] == [], report["errors"]
    assert report["warnings"] == [], report["warnings"]
    assert not [line for line in report["log"] if "ERROR" in line], report["log"]


def test_isatools_reads_plots_captures_and_files(isa, isatab_tools, demo_campaign):
    summary = isatab_tools.load(isa.folder)
    plots = pd.read_csv(demo_campaign.parent / "plots.csv", dtype=str)
    (study,) = summary["studies"]  # one trial
    assert sorted(study["sample_names"]) == sorted(plots["plot_id"])
    assert study["sources"] == plots["variety"].nunique()
    (assay,) = study["assays"]
    assert assay["measurement_type"] == "phenotyping"
    assert assay["technology_type"] == "plot level analysis"
    canopy = pd.read_csv(demo_campaign.parent / "captures.csv", dtype=str)
    canopy = canopy[canopy["kind"] == "canopy"]
    assert assay["samples"] == len(plots)
    assert assay["process_sequence"] >= len(canopy)  # one phenotyping per capture
    factors = {f["name"] for f in study["factors"]}
    assert "nitrogen fertilisation at tillering" in factors


MANDATORY_STUDY_COMMENTS = (
    "Study Start Date",
    "Study Contact Institution",
    "Study Country",
    "Study Experimental Site",
    "Description of Growth Facility",
    "Trait Definition File",
)


def test_every_mandatory_miappe_field_is_present(isa, isatab_tools):
    """MIAPPE v1.1 checklist, cardinality 1 or 1+ (isatools does not check the comments)."""
    s = isatab_tools.load(isa.folder)
    assert s["title"] and s["identifier"]
    assert s["comments"]["MIAPPE version"] == "1.1"
    assert s["contacts"], "a person"
    for person in s["contacts"]:
        assert person["last_name"] and person["roles"] and person["affiliation"], person
    for study in s["studies"]:
        assert study["identifier"] and study["title"]
        for key in MANDATORY_STUDY_COMMENTS:
            assert study["comments"].get(key), key
        (design,) = study["design_descriptors"]
        assert design["comments"]["Study Design Description"]
        assert design["comments"]["Observation Unit Description"]
        for f in study["factors"]:  # factor type and 2+ values
            assert f["type"]["term"], f
            assert len(f["comments"]["Study Factor Values"].split(";")) >= 2, f
        assert all(c["Organism"] for c in study["source_characteristics"].values())
        units = study["sample_characteristics"].values()
        assert all(c["Observation Unit Type"] == "plot" for c in units)


def test_trait_definitions_and_data_file(isa, demo_campaign):
    tdf = pd.read_csv(isa.folder / "tdf.txt", sep="\t", dtype=str, keep_default_na=False)
    assert tdf["Variable ID"].is_unique
    for col in ("Trait", "Method", "Scale"):
        assert (tdf[col] != "").all(), col
    row = tdf.set_index("Variable ID").loc["ear_density_measured"]
    assert row["Variable Accession Number"] == "CO_321:0001365"
    (data,) = [p for p in isa.folder.glob("d_*.txt") if "_plot" not in p.name]
    d = pd.read_csv(data, sep="\t")
    assert set(d.columns[3:]) <= set(tdf["Variable ID"])
    con = duckdb.connect(str(demo_campaign.parent / "results" / "results.duckdb"),
                         read_only=True)  # fmt: skip
    t = con.execute("SELECT * FROM traits WHERE plot_id <> '' AND trait = 'ndvi'").df()
    con.close()
    d = d.set_index("Assay Name")
    for r in t.itertuples():
        np.testing.assert_equal(d.at[r.capture_id, f"ndvi@{r.organ}"], r.value)
