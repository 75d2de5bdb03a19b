"""Bad data gets one clear message and the run goes on: a bit depth the images exceed, an
exposure in milliseconds."""

from __future__ import annotations

import pandas as pd

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.runner import run_campaign


def test_images_beyond_the_declared_bit_depth_are_flagged_not_fatal(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=2, n_plots=1, seed=4)
    rig = campaign.parent / "rig.toml"
    rig.write_text(rig.read_text().replace("bit_depth = 10", "bit_depth = 8", 1))  # ms800
    manifest = campaign.parent / "captures.csv"
    df = pd.read_csv(manifest, dtype=str, keep_default_na=False)
    df.loc[df.capture_id == "C002", "exposure_ms800"] = "12"  # milliseconds, not seconds
    df.to_csv(manifest, index=False)
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    said = {p.where: p for p in summary.problems}
    depth = said["cameras.ms800.bit_depth"]
    assert depth.severity == "error" and depth.from_data and "bit_depth" in depth.fix
    exposure = said["line 3, column 'exposure_ms800'"]
    assert "milliseconds" in exposure.message
    assert summary.n_captures == 2  # the run went on
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    flagged = traits[(traits.capture_id == "C001") & (traits.step == "plant")].qc
    assert flagged.str.contains("saturated:ms800").all()  # each value says it is suspect
