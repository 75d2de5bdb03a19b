"""The observation variables and their Crop Ontology terms, against the CO_321 dictionary
(``crop_ontology_wheat/wheat_TD.csv`` of the shared data)."""

from __future__ import annotations

import pandas as pd
import pytest

from phenofuse.agronomy.references import VARIABLES
from phenofuse.export.variables import (
    ANALYSIS_TRAITS,
    TRAITS,
    image_variable,
    ontology_table,
    ontology_term,
)

#: Look-alikes that must never be mapped: a 1-9 compactness score of one spike called "spike
#: density", a 1-9 rating of the flag leaf's angle, a canopy temperature variable whose
#: scale is % in the source.
LOOK_ALIKES = {"CO_321:0000055", "CO_321:1000163", "CO_321:0001362", "CO_321:0500008",
               "CO_321:0501042", "CO_321:0001094"}  # fmt: skip


@pytest.fixture(scope="module")
def co321(shared_data) -> pd.DataFrame:
    d = pd.read_csv(shared_data / "crop_ontology_wheat" / "wheat_TD.csv", sep=";", dtype=str,
                    keep_default_na=False)  # fmt: skip
    return d[[c for c in d.columns if not c.startswith("Unnamed")]]


def test_every_term_exists_with_its_name(co321):
    traits = dict(zip(co321["Trait ID"], co321["Trait name"], strict=True))
    variables = co321.set_index("Variable ID")
    for (trait, organ), term in ontology_table().items():
        assert term.relation in ("variable", "trait", "none"), trait
        if term.relation == "none":
            assert not term.trait_id and not term.variable_id, trait
            assert term.note, f"{trait}@{organ}: say why there is no term"
            continue
        assert traits[term.trait_id].strip() == term.trait_name, trait
        if term.relation == "variable":
            row = variables.loc[term.variable_id]
            assert row["Variable name"] == term.variable_name
            assert row["Trait ID"] == term.trait_id  # the variable measures that trait
        else:
            assert not term.variable_id


def test_no_look_alike_is_mapped():
    for term in ontology_table().values():
        assert term.trait_id not in LOOK_ALIKES and term.variable_id not in LOOK_ALIKES


def test_every_trait_of_the_vocabulary_is_in_the_table():
    """A trait without a row would be exported as 'not looked up': every trait of the
    vocabulary, the analysis and the reference variables has a row (a term, or 'none' and
    why)."""
    table = ontology_table()
    names = {t for t, _ in table}
    for trait in [*TRAITS, *ANALYSIS_TRAITS, *VARIABLES]:
        assert trait in names, trait


def test_variable_scale_matches_the_unit(co321):
    """Where a whole CO_321 variable is claimed (trait, method and scale), its scale is the
    unit phenofuse writes."""
    from phenofuse.agronomy.references import VARIABLES

    scales = dict(zip(co321["Variable ID"], co321["Scale name"], strict=True))
    same = {("spike/m2", "ears/m2")}
    for (trait, _), term in ontology_table().items():
        if term.relation == "variable":
            assert (scales[term.variable_id], VARIABLES[trait].unit) in same, trait


def test_organ_and_band_patterns():
    assert ontology_term("brf_800", "leaves").relation == "none"
    assert ontology_term("ndvi", "image").trait_id == "CO_321:0000301"
    assert ontology_term("ndvi", "sunny_leaves").relation == "none"
    assert ontology_term("ndre", "plant").relation == "none"  # "*" row
    v = image_variable("brf_720", "sunny_leaves", "1", ("m1", "m1", "m2"))
    assert v.id == "brf_720@sunny_leaves"
    assert "720 nm" in v.trait_name and "sunlit leaf" in v.trait_name
    assert "median over the sunlit leaf pixels" in v.method
    assert v.methods == ("m1", "m2")
    assert ontology_term("made_up", "plant").relation == "none"


def test_docs_list_the_mapping_table():
    """docs/export.md#ontology shows crop_ontology.csv row for row."""
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "export.md").read_text(encoding="utf-8")
    rows = set()
    for line in doc.splitlines():
        if line.startswith("| `") and line.count("|") >= 7:
            cells = [c.strip() for c in line.strip("|").split("|")]
            trait, organ, relation = cells[0].strip("`"), cells[1], cells[2]
            if relation in ("variable", "trait", "none"):
                ids = tuple(c.split(" ")[0] for c in cells[3:5])
                rows.add((trait, "" if organ == "—" else organ, relation, ids))
    table = {
        (t, o, term.relation, (term.trait_id, term.variable_id))
        for (t, o), term in ontology_table().items()
    }
    assert rows == table
