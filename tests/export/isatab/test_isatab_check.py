"""The isatools harness can pass and fail: a small hand-written MIAPPE v1.1 plant phenotyping
ISA-Tab (data/miappe_wheat: two wheat plots, one phenotyping assay, trait definition file and
data file) validates cleanly, and broken copies of it yield validator errors."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import pytest

VALID = Path(__file__).parent / "data" / "miappe_wheat"


def read_tsv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def broken_copy(tmp_path: Path, edits: dict[str, list[tuple[str, str]]], drop=()) -> Path:
    """A copy of the valid ISA-Tab with text replacements per file and files removed."""
    folder = tmp_path / "isatab"
    shutil.copytree(VALID, folder)
    for name, replacements in edits.items():
        text = (folder / name).read_text(encoding="utf-8")
        for old, new in replacements:
            assert old in text, f"{old!r} not in {name}"
            text = text.replace(old, new)
        (folder / name).write_text(text, encoding="utf-8")
    for name in drop:
        (folder / name).unlink()
    return folder


def error_codes(report: dict) -> set[int]:
    return {e["code"] for e in report["errors"]}


def test_valid_miappe_isatab_validates(isatab_tools):
    report = isatab_tools.validate(VALID)
    assert report["validation_finished"] is True
    assert report["errors"] == [], report
    assert report["warnings"] == [], report
    assert report["investigation"] == "i_investigation.txt"


def test_valid_miappe_isatab_loads(isatab_tools):
    summary = isatab_tools.load(VALID)
    assert summary["identifier"] == "phenofuse:inv-wheat-2024"
    assert summary["comments"]["MIAPPE version"] == "1.1"
    [study] = summary["studies"]
    assert study["filename"] == "s_wheat.txt"
    assert (study["sources"], study["samples"], study["process_sequence"]) == (2, 2, 2)
    assert study["sample_names"] == ["plot_001", "plot_002"]
    for characteristics in study["sample_characteristics"].values():
        assert characteristics["Observation Unit Type"] == "plot"
    for characteristics in study["source_characteristics"].values():
        assert characteristics["Organism"] == "NCBITAXON:4565"
    [assay] = study["assays"]
    assert assay["filename"] == "a_phenotyping.txt"
    assert (assay["measurement_type"], assay["technology_type"]) == (
        "phenotyping",
        "plot level analysis",
    )
    assert assay["data_files"] == 3 and "d_phenotyping.txt" in assay["data_file_names"]
    assert [p["name"] for p in study["protocols"]] == [
        "Growth",
        "Phenotyping",
        "Data Transformation",
    ]
    assert study["protocols"][0]["parameters"] == ["Sowing density"]
    assert study["factors"][0]["name"] == "Fertilizer regime"
    assert study["factors"][0]["comments"]["Study Factor Values"] == "N0;N1"
    # MIAPPE's design comments sit on the design descriptor in the isatools model
    [design] = study["design_descriptors"]
    assert design["accession"] == "CO_715:0000145"
    assert design["comments"]["Observation Unit Level Hierarchy"] == "block>plot"
    for key in ("Study Start Date", "Study Country", "Study Experimental Site", "Study Latitude"):
        assert study["comments"][key], key
    assert study["comments"]["Trait Definition File"] == "tdf.txt"
    assert study["comments"]["Study Data File Link"] == "d_phenotyping.txt"


def test_sample_trait_and_data_files_agree():
    """The data file's columns are the trait definition file's Variable IDs, and its rows are
    the assay's Assay Names (no isatools involved: ISA-Tab does not cover these files)."""
    variables = [row["Variable ID"] for row in read_tsv(VALID / "tdf.txt")]
    data = read_tsv(VALID / "d_phenotyping.txt")
    assay = read_tsv(VALID / "a_phenotyping.txt")
    assert list(data[0])[3:] == variables
    assert [row["Assay Name"] for row in data] == [row["Assay Name"] for row in assay]


def test_bundled_isatools_configurations_reject_phenotyping(isatab_tools):
    report = isatab_tools.validate(VALID, config="isatools")
    assert 4002 in error_codes(report)  # no configuration for phenotyping / plot level analysis


BROKEN = {
    "study file missing": ({}, ["s_wheat.txt"], 6),
    "assay file missing": ({}, ["a_phenotyping.txt"], 8),
    "investigation section missing": (
        {"i_investigation.txt": [("STUDY PROTOCOLS\n", "")]},
        [],
        0,  # isatools cannot parse the file: "Unknown/System Error"
    ),
    "mandatory investigation field missing": (
        {"i_investigation.txt": [("Investigation Title\t", "Investigation Tittle\t")]},
        [],
        5,
    ),
    "required investigation value empty": (
        {
            "i_investigation.txt": [
                ("Investigation Identifier\tphenofuse:inv-wheat-2024", "Investigation Identifier\t")
            ]
        },
        [],
        4003,
    ),
    "broken assay column": (
        {"a_phenotyping.txt": [("\tRaw Data File\t", "\tRaw Data Fil\t")]},
        [],
        4014,
    ),
    "broken study column": (
        {"s_wheat.txt": [("Characteristics[Organism]", "Characteristic[Organism]")]},
        [],
        4014,
    ),
    "assay sample not in study": (
        {"a_phenotyping.txt": [("plot_002\tPhenotyping", "plot_003\tPhenotyping")]},
        [],
        1013,
    ),
    "undeclared protocol": (
        {"a_phenotyping.txt": [("\tData Transformation\t", "\tImage analysis\t")]},
        [],
        1007,
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_isatab_yields_errors(isatab_tools, tmp_path, case):
    edits, drop, code = BROKEN[case]
    report = isatab_tools.validate(broken_copy(tmp_path, edits, drop))
    assert report["errors"], report
    assert code in error_codes(report), report


def test_some_findings_are_only_logged(isatab_tools, tmp_path):
    """An undeclared protocol parameter is no error nor warning, only a log line: tests of an
    export should also look at ``report["log"]``."""
    edits = {"s_wheat.txt": [("Parameter Value[Sowing density]", "Parameter Value[Seed density]")]}
    report = isatab_tools.validate(broken_copy(tmp_path, edits))
    assert report["errors"] == [] and report["warnings"] == []
    assert any(line.startswith("ERROR:") and "Seed density" in line for line in report["log"])


def test_miappe_configuration_checks_observation_unit_type(isatab_tools, tmp_path):
    edits = {"s_wheat.txt": [("\tplot\tblock:1;plot:1", "\tparcel\tblock:1;plot:1")]}
    report = isatab_tools.validate(broken_copy(tmp_path, edits))
    assert [w["code"] for w in report["warnings"]] == [4011], report


def test_load_failure_is_reported(isatab_tools, tmp_path):
    """isatools 0.14.3 cannot load a design descriptor that has comments but no Study Design
    Type (MIAPPE: type optional, description mandatory); the harness raises its error."""
    edits = {
        "i_investigation.txt": [
            ("Study Design Type\tcomplete block design", "Study Design Type\t"),
            ("Term Accession Number\tCO_715:0000145", "Term Accession Number\t"),
            ("Study Design Type Term Source REF\tCO_715", "Study Design Type Term Source REF\t"),
        ]
    }
    folder = broken_copy(tmp_path, edits)
    assert isatab_tools.validate(folder)["errors"] == []  # the validator finds nothing wrong
    with pytest.raises(isatab_tools.Error, match="AttributeError"):
        isatab_tools.load(folder)


def test_folder_without_investigation_is_a_harness_error(isatab_tools, tmp_path):
    (tmp_path / "s_wheat.txt").write_text("Source Name\n", encoding="utf-8")
    with pytest.raises(isatab_tools.Error, match="exactly one i_"):
        isatab_tools.validate(tmp_path)
