"""Fixtures of the report tests: one small campaign run shared by the module tests."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.runner import run_campaign

#: The capture whose 800-nm image is replaced by garbage.
BROKEN = "C003"


def make_campaign(root: Path) -> Path:
    """tiny_campaign(8 captures, 4 plots) over two dates 14 days apart, C003's master image
    broken; returns campaign.toml (not run)."""
    toml = tiny_campaign(root, n_captures=8, n_plots=4)
    cap = pd.read_csv(root / "captures.csv", dtype=str, keep_default_na=False)
    times = pd.to_datetime(cap["time"])
    cap.loc[4:, "time"] = [(t + pd.Timedelta(days=14)).isoformat() for t in times[4:]]
    cap.to_csv(root / "captures.csv", index=False)
    (root / "images" / f"{BROKEN}_ms800.tif").write_bytes(b"this is not a TIFF file")
    return toml


@pytest.fixture(scope="session")
def campaign_run(tmp_path_factory) -> Path:
    """A run tiny campaign: returns its campaign.toml (results under ``results/``)."""
    root = tmp_path_factory.mktemp("report_campaign")
    toml = make_campaign(root)
    run_campaign(toml, workers=1, progress=False)
    return toml
