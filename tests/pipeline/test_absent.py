"""Nothing is silently absent: a step that cannot run on a capture leaves a qc record naming
the traits it would have made and the input they need."""

from __future__ import annotations

import pandas as pd

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.runner import run_campaign


def test_a_missing_sensor_names_the_traits_and_the_input(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=2, n_plots=1, seed=5)
    manifest = campaign.parent / "captures.csv"
    df = pd.read_csv(manifest, dtype=str, keep_default_na=False)
    df.loc[df.capture_id == "C002", "ms800"] = ""  # an RGB-pair-only capture
    df.to_csv(manifest, index=False)
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    qc = {r.capture_id: {q["reason"]: q for q in r.qc} for r in summary.results}
    # the tiny rig has an 800-nm master and an RGB pair, no thermal, one band
    register = qc["C002"]["not_applicable:register"]
    assert "this capture has no ms800 image" in register["message"]
    assert register["severity"] == "info"
    brf = qc["C002"]["not_applicable:brf"]
    assert "brf_<nm>" in brf["message"] and "cloudiness_index" in brf["message"]
    assert "not_applicable:register" not in qc["C001"]  # the full capture ran it
    # RGB-only capture: the plant step still ran (Excess Red), so no record for it
    assert "not_applicable:plant" not in qc["C002"]


def test_a_rig_without_a_stereo_pair_says_so(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=5)
    rig = campaign.parent / "rig.toml"
    text = rig.read_text()
    rig.write_text(text[: text.index("[stereo]")])  # the pair's cameras stay, unpaired
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    qc = {q["reason"]: q for q in summary.results[0].qc}
    message = qc["not_applicable:stereo"]["message"]
    assert "height_median" in message
    assert "the rig has no stereo pair ([stereo] of rig.toml)" in message


def test_a_rig_without_thermal_or_weather_says_why_temperature_is_absent(tmp_path):
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=5)
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    qc = {q["reason"]: q for q in summary.results[0].qc}
    assert "the rig has no thermal camera" in qc["no_thermal:temperature"]["message"]
    assert qc["no_thermal:temperature"]["severity"] == "info"
    assert "680" in qc["index_unavailable:ndvi"]["message"]  # an 800-nm-only rig
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    # info records explain what is absent; they do not flag the values that were made
    made = traits[traits.step == "traits"]
    assert len(made) and not made.qc.str.contains("no_thermal|index_unavailable").any()
