"""build_report's I/O: atomic replacement, store left untouched, raster reading, the CLI."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from phenofuse.io.images import write_tiff
from phenofuse.report import build as B
from phenofuse.report import build_report
from phenofuse.report.cli import report
from phenofuse.report.data import capture_rasters, load_report_data


@pytest.fixture
def results_copy(campaign_run, tmp_path) -> Path:
    """A private copy of the run's results folder (tests here rebuild and break reports)."""
    dst = tmp_path / "results"
    shutil.copytree(campaign_run.parent / "results", dst, ignore=shutil.ignore_patterns("report"))
    return dst


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.slow
def test_build_replaces_the_folder_atomically_and_never_writes_the_store(
    campaign_run, results_copy, monkeypatch
):
    db = results_copy / "results.duckdb"
    before = _digest(db)
    first = build_report(results_copy, campaign_run)
    assert first == results_copy / "report" / "index.html"
    (first.parent / "stale.png").write_bytes(b"old")
    second = build_report(results_copy)  # campaign.toml found from the runs table
    assert second.read_text().count("<title>tiny — phenofuse report</title>") == 1
    assert not (second.parent / "stale.png").exists()
    assert sorted(p.name for p in results_copy.iterdir() if p.name.startswith(".report")) == []
    assert _digest(db) == before  # read-only connection: the store is unchanged

    def broken(data, folder):
        (folder / "half.png").write_bytes(b"x")
        raise RuntimeError("disk full")

    monkeypatch.setattr(B, "render_report", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        build_report(results_copy, campaign_run)
    # the previous report is intact and no temporary folder is left behind
    assert second.read_text().startswith("<!DOCTYPE html>")
    assert not (second.parent / "half.png").exists()
    assert [p.name for p in results_copy.iterdir() if p.name.startswith(".report")] == []


@pytest.mark.slow
def test_load_report_data_reads_the_store(campaign_run):
    data = load_report_data(campaign_run.parent / "results", campaign_run)
    assert data.campaign == "tiny" and data.timezone == "Europe/Brussels"
    assert len(data.captures) == 8 and set(data.plots["treatment"]) == {"N0", "N1", "N2"}
    assert data.run["status"] == "finished"
    assert (data.qc["severity"] == "error").any()


def test_missing_store_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="phenofuse run"):
        build_report(tmp_path)


def test_capture_rasters_picks_800nm_and_skips_corrupt_files(tmp_path):
    d = tmp_path / "C1"
    d.mkdir()
    bands = [np.full((4, 5), v, np.float32) for v in (0.05, 0.08, 0.45)]
    write_tiff(d / "brf.tif", bands)
    (d / "frame.json").write_text(json.dumps({"band_nm": [550.0, 680.0, 800.0]}))
    (d / "labels.tif").write_bytes(b"corrupt")
    (d / "rgb_left").mkdir()
    write_tiff(d / "rgb_left" / "height.tif", np.full((4, 5), 0.7, np.float32))
    write_tiff(d / "aligned_rgb_left.tif", np.zeros((4, 5, 3), np.uint16))
    r = capture_rasters(d)
    assert r.brf_nm == 800.0 and np.allclose(r.brf, 0.45)
    assert r.labels is None  # unreadable: left out, not fatal
    assert r.height_grid == "rgb_left" and np.allclose(r.height, 0.7)
    assert r.rgb is not None and r.rgb.shape == (4, 5, 3) and r.rgb_sensor == "rgb_left"
    empty = capture_rasters(tmp_path / "nothing_here")
    assert empty.brf is None and empty.labels is None and empty.height is None


@pytest.mark.slow
def test_report_command(campaign_run, tmp_path):
    app = typer.Typer()
    app.command()(report)
    res = CliRunner().invoke(app, [str(campaign_run)])
    assert res.exit_code == 0, res.output
    assert "report/index.html" in res.output
    missing = CliRunner().invoke(app, [str(tmp_path / "nope.toml")])
    assert missing.exit_code == 2
