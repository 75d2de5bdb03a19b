"""Per-capture inputs of the camera model: ``gain_<sensor>`` in captures.csv, the black level
in an image's metadata, and their way through validation, the BRF and the cache."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile
import tomli_w

from phenofuse.capture import Capture, parse_manifest, read_black_level
from phenofuse.config import RigConfig
from phenofuse.examples import tiny_campaign
from phenofuse.io.images import InputError
from phenofuse.io.tables import manifest_columns, parse_gain, read_table
from phenofuse.pipeline.runner import run_campaign
from phenofuse.validate import validate_campaign

#: 50714 = TIFF/DNG BlackLevel, one SHORT per Bayer cell (as MicaSense writes it).
BLACK_TAG = 50714


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return tiny_campaign(tmp_path_factory.mktemp("pristine") / "c", n_captures=2, n_plots=1)


@pytest.fixture
def campaign(pristine, tmp_path) -> Path:
    shutil.copytree(pristine.parent, tmp_path / "c")
    return tmp_path / "c" / "campaign.toml"


def _set_column(campaign: Path, column: str, values: list[str]) -> None:
    path = campaign.parent / "captures.csv"
    df = read_table(path)
    df[column] = values
    df.to_csv(path, index=False)


def _brf(campaign: Path, capture: str = "C001") -> np.ndarray:
    return tifffile.imread(campaign.parent / "results" / "captures" / capture / "brf.tif")


def test_parse_gain_cells():
    assert parse_gain("") == 1.0 and parse_gain("2") == 2.0 and parse_gain("0.5") == 0.5
    for bad in ("x", "0", "-1", "inf", "nan"):
        with pytest.raises(ValueError, match="gain"):
            parse_gain(bad)
    cols = manifest_columns(["ms800"], gains=True)
    assert cols.index("gain_ms800") == cols.index("exposure_ms800") + 1
    assert "gain_ms800" not in manifest_columns(["ms800"])


def test_manifest_gains_default_to_one(campaign):
    _set_column(campaign, "gain_ms800", ["2", ""])
    rig = RigConfig.load(campaign.parent / "rig.toml")
    df = read_table(campaign.parent / "captures.csv")
    captures, issues = parse_manifest(df, rig, campaign.parent, None)
    assert [c.gain("ms800") for c in captures] == [2.0, 1.0]
    assert captures[0].gain("rgb_left") == 1.0  # no column: 1
    assert not issues
    df.loc[1, "gain_ms800"] = "-3"
    captures, issues = parse_manifest(df, rig, campaign.parent, None)
    assert captures[1].gain("ms800") == 1.0
    assert [(i.column, i.reason, i.fatal_for_row) for i in issues] == [
        ("gain_ms800", "manifest:gain:ms800", False)
    ]


def test_validate_reports_bad_gains_by_line_and_column(campaign):
    _set_column(campaign, "gain_ms800", ["2", "abc"])
    report = validate_campaign(campaign)
    errors = [p for p in report.errors if "gain_ms800" in p.where]
    assert len(errors) == 1 and errors[0].where == "line 3, column 'gain_ms800'"
    assert "not a number" in errors[0].message
    assert not any("gain_ms800" in p.where and "unknown" in p.message for p in report.problems)
    _set_column(campaign, "gain_ms800", ["2", ""])
    assert not [p for p in validate_campaign(campaign).problems if "gain" in p.where]


def test_gain_divides_the_dn_and_reruns_the_brf(campaign):
    """gain 2 halves the BRF of the same DN; changing the gain recomputes the brf step and
    its dependants (traits), and reuses the others."""
    assert run_campaign(campaign, workers=1, progress=False, report=False).exit_code == 0
    one = _brf(campaign)
    _set_column(campaign, "gain_ms800", ["2", ""])
    computed: dict[str, set[str]] = {}

    def record(result):
        computed[result.capture_id] = set(result.computed)

    summary = run_campaign(campaign, workers=1, progress=False, report=False, on_result=record)
    assert summary.exit_code == 0
    np.testing.assert_allclose(_brf(campaign), one / 2.0, rtol=1e-6)
    assert {"brf", "traits"} <= computed["C001"]
    assert not computed["C001"] & {"stereo", "register", "plant"}
    assert computed["C002"] == set()


def _tag_black_level(path: Path, level: int) -> None:
    img = tifffile.imread(path)
    tifffile.imwrite(
        path,
        (img.astype(np.int64) + level).astype(np.uint16),
        extratags=[(BLACK_TAG, "H", 4, (level,) * 4, True)],
    )


def test_black_level_from_image_metadata(campaign, tmp_path):
    """black_level = "metadata" reads the image's BlackLevel tag: the same BRF as the number
    written in rig.toml, and different from no black level."""
    rows = pd.read_csv(campaign.parent / "captures.csv", dtype=str)
    for cell in rows["ms800"]:
        _tag_black_level(campaign.parent / cell, 40)
    rig_path = campaign.parent / "rig.toml"
    rig = tomllib.loads(rig_path.read_text())

    def run_with(black) -> np.ndarray:
        rig["cameras"]["ms800"]["black_level"] = black
        rig_path.write_text(tomli_w.dumps(rig))
        run_campaign(campaign, workers=1, progress=False, report=False)
        return _brf(campaign)

    from_tag, number, none = run_with("metadata"), run_with(40), run_with(0)
    np.testing.assert_array_equal(from_tag, number)
    assert np.nanmedian(none) > np.nanmedian(number) * 1.02

    first = campaign.parent / rows["ms800"].iloc[0]
    assert read_black_level(first) == 40.0
    plain = tmp_path / "plain.tif"
    tifffile.imwrite(plain, np.zeros((4, 4), np.uint16))
    assert read_black_level(plain) is None
    cap = Capture("x", "", pd.Timestamp.now(tz="UTC").to_pydatetime(), "canopy", {"ms800": plain})
    with pytest.raises(InputError) as err:
        cap.black_level("ms800")
    assert err.value.reason == "no_black_level:ms800"
