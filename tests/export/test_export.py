"""``phenofuse export`` on the demo's simulated trial: wide round trip, BrAPI schemas,
provenance, the MIAPPE fields, and no silent overwrite.

The campaign is the demo's (tests/export/conftest.py ``demo_campaign``), run and analysed once
per session; the exports read its results database.
"""

from __future__ import annotations

import json
import shutil

import duckdb
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.export import ExportExistsError, export_campaign


@pytest.fixture(scope="module")
def exports(demo_campaign, tmp_path_factory):
    """One export per format, into a fresh folder."""
    out = tmp_path_factory.mktemp("exports")
    return {fmt: export_campaign(demo_campaign, fmt, out / fmt) for fmt in ("wide", "brapi")}


@pytest.fixture
def campaign(demo_campaign):
    return demo_campaign


def _store(campaign, sql: str) -> pd.DataFrame:
    con = duckdb.connect(str(campaign.parent / "results" / "results.duckdb"), read_only=True)
    try:
        con.execute("SET TimeZone = 'Europe/Brussels'")
        return con.execute(sql).df()
    finally:
        con.close()


def test_wide_capture_level_equals_the_store(campaign, exports):
    """Every value of the trait table is in capture.parquet and capture.csv, exactly."""
    folder = exports["wide"].folder
    traits = _store(campaign, "SELECT capture_id, organ, trait, value FROM traits")
    for name, read in (("capture.parquet", pd.read_parquet), ("capture.csv", pd.read_csv)):
        wide = read(folder / name).set_index("capture_id")
        got = [wide.at[r.capture_id, f"{r.trait}@{r.organ}"] for r in traits.itertuples()]
        np.testing.assert_array_equal(np.asarray(got, float), traits["value"].to_numpy(float))
        # and nothing else: one column per (trait, organ) besides the identifiers
        variables = {f"{t}@{o}" for t, o in zip(traits.trait, traits.organ, strict=True)}
        assert variables <= set(wide.columns)
    captures = _store(campaign, "SELECT capture_id FROM captures")
    assert sorted(pd.read_parquet(folder / "capture.parquet")["capture_id"]) == sorted(
        captures["capture_id"]
    )


def test_wide_plot_date_level_equals_the_store(campaign, exports):
    """plot_date.csv: per plot, local date and variable, the mean of the unflagged values of
    the canopy captures, as DuckDB computes it from the store."""
    expected = _store(
        campaign,
        """SELECT t.plot_id, strftime(CAST(t.time AS DATE), '%Y-%m-%d') AS date,
                  t.trait || '@' || t.organ AS variable, avg(t.value) AS value,
                  count(DISTINCT t.capture_id) AS n
           FROM traits t JOIN captures c USING (capture_id)
           WHERE c.kind = 'canopy' AND t.plot_id <> '' AND coalesce(t.qc, '') = ''
                 AND isfinite(t.value)
           GROUP BY ALL""",
    )
    assert len(expected) > 100
    wide = pd.read_csv(exports["wide"].folder / "plot_date.csv", dtype={"plot_id": str})
    wide = wide.set_index(["plot_id", "date"])
    got = [wide.at[(r.plot_id, r.date), r.variable] for r in expected.itertuples()]
    np.testing.assert_allclose(got, expected["value"], rtol=1e-12)
    # the references, in their canonical units, beside the image traits
    refs = pd.read_csv(campaign.parent / "references.csv")
    lai = refs[refs.variable == "LAI"]
    got = [wide.at[(r.plot_id, r.date), "lai_measured"] for r in lai.itertuples()]
    np.testing.assert_allclose(got, lai["value"], rtol=1e-12)


def test_data_dictionary_describes_every_column(campaign, exports):
    folder = exports["wide"].folder
    dd = pd.read_csv(folder / "data_dictionary.csv", keep_default_na=False)
    assert dd["variable"].is_unique
    units = _store(campaign, "SELECT DISTINCT trait || '@' || organ AS v, unit FROM traits")
    unit_of = dict(zip(dd["variable"], dd["unit"], strict=True))
    for r in units.itertuples():
        assert unit_of[r.v] == (r.unit or "1"), r.v
    fixed = {"capture_id", "plot_id", "time", "date", "kind", "status", "qc", "value_qc",
             "n_captures", *pd.read_csv(campaign.parent / "plots.csv").columns}  # fmt: skip
    for level in ("capture", "plot_date"):
        columns = set(pd.read_csv(folder / f"{level}.csv", nrows=0).columns) - fixed
        listed = dd.loc[[level in t.split(",") for t in dd["tables"]], "variable"]
        assert columns == set(listed), level
    # mapped traits carry their Crop Ontology ids, the others say there is none
    row = dd.set_index("variable").loc["height_p95@plant"]
    assert (row.co_trait_id, row.ontology_relation) == ("CO_321:0000020", "trait")
    assert dd.set_index("variable").loc["ndre@plant", "ontology_relation"] == "none"


def test_provenance_names_version_config_and_run(campaign, exports):
    run = _store(campaign, "SELECT run_id, config_hash, phenofuse_version FROM runs")
    for fmt, result in exports.items():
        prov = json.loads((result.folder / "provenance.json").read_text())
        assert prov["run_id"] == run["run_id"].iloc[-1], fmt
        assert prov["run_config_hash"] == run["config_hash"].iloc[-1]
        assert prov["config_hash"] == run["config_hash"].iloc[-1]  # nothing changed since
        assert prov["software_version"] == run["phenofuse_version"].iloc[-1]
        assert prov["format"] == fmt


def _documents(folder):
    return {p.stem: json.loads(p.read_text()) for p in folder.glob("*.json")}


# the wire format's entity schema of each file (germplasm: not in the copied OpenAPI modules)
ENTITIES = {
    "trials": "Trial",
    "locations": "Location",
    "studies": "Study",
    "observationunits": "ObservationUnit",
    "observationvariables": "ObservationVariable",
    "observations": "Observation",
    "images": "Image",
    "germplasm": "Germplasm",
}


def test_brapi_documents_validate_against_the_wire_format(exports, brapi_openapi):
    docs = _documents(exports["brapi"].folder)
    assert set(ENTITIES) <= set(docs)
    for name, entity in ENTITIES.items():
        if entity not in brapi_openapi.names:
            continue
        assert docs[name], name
        for doc in docs[name]:
            assert brapi_openapi.errors(entity, doc) == [], (name, doc)


def test_brapi_documents_validate_against_the_data_model(exports, brapi_datamodel):
    """The data model (a development branch of BrAPI) holds observationUnitPosition as a list
    where the v2.1 wire format, which the export writes, has one object: that one field is
    checked in the data model's shape, the rest of the document as written."""
    docs = _documents(exports["brapi"].folder)
    for name, entity in ENTITIES.items():
        for doc in docs[name]:
            if "observationUnitPosition" in doc:
                doc = {**doc, "observationUnitPosition": [doc["observationUnitPosition"]]}
            assert brapi_datamodel.errors(entity, doc) == [], (name, doc)


def test_brapi_links_resolve(exports, campaign):
    """Every id a document refers to exists, and the observations are the store's values."""
    docs = _documents(exports["brapi"].folder)
    ids = {
        "study": {d["studyDbId"] for d in docs["studies"]},
        "unit": {d["observationUnitDbId"] for d in docs["observationunits"]},
        "variable": {d["observationVariableDbId"] for d in docs["observationvariables"]},
        "observation": {d["observationDbId"] for d in docs["observations"]},
        "germplasm": {d["germplasmDbId"] for d in docs["germplasm"]},
    }
    assert len(ids["observation"]) == len(docs["observations"])
    for o in docs["observations"]:
        assert o["observationUnitDbId"] in ids["unit"]
        assert o["observationVariableDbId"] in ids["variable"]
        assert o["studyDbId"] in ids["study"]
    for u in docs["observationunits"]:
        assert u["germplasmDbId"] in ids["germplasm"]
        assert {t["factor"] for t in u["treatments"]} >= {"nitrogen fertilisation at tillering"}
    for im in docs["images"]:
        assert im["observationUnitDbId"] in ids["unit"]
        assert set(im["observationDbIds"]) <= ids["observation"]
        assert (campaign.parent / im["imageURL"]).is_file()
    # image values: one observation per value of a plot's capture, with its time and capture
    traits = _store(campaign, "SELECT * FROM traits WHERE plot_id <> '' AND isfinite(value)")
    by_id = {o["observationDbId"]: o for o in docs["observations"]}
    for r in traits.itertuples():
        o = by_id[f"{r.capture_id}:{r.trait}@{r.organ}"]
        assert float(o["value"]) == r.value
        assert pd.Timestamp(o["observationTimeStamp"]) == pd.Timestamp(r.time)
        assert o["additionalInfo"]["capture_id"] == r.capture_id


def test_demo_has_every_mandatory_miappe_field(exports):
    assert exports["wide"].missing == []


def test_without_study_section_one_warning_lists_the_missing_fields(campaign, tmp_path):
    folder = tmp_path / "nostudy"
    shutil.copytree(campaign.parent, folder, ignore=shutil.ignore_patterns("images", "truth"))
    text = (folder / "campaign.toml").read_text()
    (folder / "campaign.toml").write_text(text.split("[study]")[0])
    res = CliRunner().invoke(app, ["export", str(folder / "campaign.toml"), "--format", "brapi"])
    assert res.exit_code == 0, res.output
    warnings = [line for line in res.output.splitlines() if line.startswith("warning")]
    assert len(warnings) == 1
    flat = " ".join(res.output.split())
    for key in ("[study] institution", "[study] country", "[study] site_name",
                "[study] design_description", "[study] observation_unit_description",
                "[study] growth_facility_description", "[[study.people]] name"):  # fmt: skip
        assert key in flat
    assert (folder / "results" / "export" / "brapi" / "studies.json").is_file()


def test_an_export_is_never_overwritten_silently(campaign, tmp_path):
    out = tmp_path / "wide"
    first = export_campaign(campaign, "wide", out)
    stamp = (out / "provenance.json").read_text()
    with pytest.raises(ExportExistsError, match="--overwrite"):
        export_campaign(campaign, "wide", out)
    res = CliRunner().invoke(app, ["export", str(campaign), "--out", str(out)])
    assert res.exit_code == 2 and "--overwrite" in " ".join(res.output.split())
    assert (out / "provenance.json").read_text() == stamp
    again = export_campaign(campaign, "wide", out, overwrite=True)
    assert again.folder == first.folder
    assert (
        json.loads((out / "provenance.json").read_text())["exported_at"]
        >= json.loads(stamp)["exported_at"]
    )
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no leftovers
