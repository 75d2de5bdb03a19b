"""The exports on real data from another rig: the MicaSense RedEdge sample (5 bands, no
stereo pair, no thermal camera, no plots.csv treatments), imported, run and exported in
the three formats; each validates like the simulated trial's."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from phenofuse.export import export_campaign

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rededge(micasense_ran):
    """The imported, run RedEdge campaign (tests/conftest.py), exported in each format."""
    path = micasense_ran / "campaign.toml"
    out = micasense_ran / "results" / "export-tests"
    return {fmt: export_campaign(path, fmt, out / fmt) for fmt in ("miappe-isa", "brapi", "wide")}


def test_rededge_isatab_validates(rededge, isatab_tools):
    report = isatab_tools.validate(rededge["miappe-isa"].folder)
    assert report["errors"] == [] and report["warnings"] == [], report
    # the import wrote no [study]: the export says what is missing, all of it
    assert {m.key for m in rededge["miappe-isa"].missing} >= {
        "[study] institution", "[study] country", "[[study.people]] name"}  # fmt: skip


def test_rededge_brapi_validates(rededge, brapi_openapi):
    folder = rededge["brapi"].folder
    variables = json.loads((folder / "observationvariables.json").read_text())
    for v in variables:
        assert brapi_openapi.errors("ObservationVariable", v) == [], v
    ids = {v["observationVariableDbId"] for v in variables}
    # the RedEdge's own bands, and its NDVI (840/668 nm) with the canopy NDVI term
    assert {"brf_840@image", "brf_717@image", "ndvi@image"} <= ids
    ndvi = next(v for v in variables if v["observationVariableDbId"] == "ndvi@image")
    assert ndvi["trait"]["traitPUI"] == "CO_321:0000301"
    assert "R840" in ndvi["additionalInfo"]["methods_used"]
    assert not [i for i in ids if i.startswith(("temperature", "height"))]  # no such sensors
    images = json.loads((folder / "images.json").read_text())
    for im in images:
        assert brapi_openapi.errors("Image", im) == [], im
        assert im["imageWidth"] == 1280 and im["imageHeight"] == 960
    observations = json.loads((folder / "observations.json").read_text())
    for o in observations[:200]:
        assert brapi_openapi.errors("Observation", o) == [], o


def test_rededge_wide_has_the_flight_values(rededge):
    folder = rededge["wide"].folder
    wide = pd.read_parquet(folder / "capture.parquet").set_index("capture_id")
    traits = pd.read_parquet(folder.parents[1] / "traits.parquet")  # results/
    for r in traits.itertuples():
        assert wide.at[r.capture_id, f"{r.trait}@{r.organ}"] == r.value or (
            pd.isna(r.value) and pd.isna(wide.at[r.capture_id, f"{r.trait}@{r.organ}"])
        )
