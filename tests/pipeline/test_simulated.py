"""End to end on the digital twin: simulate a small campaign, run every step, compare with truth.

Stage accuracy is tested (tighter) by each stage's own tests; here the point is that the
stages are wired correctly: frames, units, band order, the panel correction, the registration
crop — a mistake in any of them moves these numbers far outside the tolerances.
"""

from __future__ import annotations

import json

import duckdb
import numpy as np
import pandas as pd
import pytest
import tifffile

from phenofuse.pipeline.runner import run_campaign
from phenofuse.simulate import simulate_campaign


def _heading_campaign(folder):
    """The tiny BBCH 65 campaign of these tests (one plot, every sensor, 10 % size)."""
    return simulate_campaign(
        folder,
        "small",
        seed=1,
        resolution_scale=0.1,
        captures_per_plot=1,
        stages_bbch=[65.0],
        treatments=[[60, 60, 60]],
        fungicide=["32-39-65"],
        cloudiness_per_date=[0.0],
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim") / "campaign"
    campaign = _heading_campaign(folder)
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    return folder, summary


def _canopy(folder):
    captures = pd.read_csv(folder / "captures.csv", dtype=str, keep_default_na=False)
    return captures[captures.kind == "canopy"].capture_id.tolist()


@pytest.mark.slow
def test_every_step_runs(run):
    folder, summary = run
    con = duckdb.connect(str(summary.output_dir / "results.duckdb"), read_only=True)
    errors = con.execute("SELECT capture_id, step, reason FROM qc WHERE severity = 'error'").df()
    assert errors.empty, errors
    steps = {s.step for r in summary.results for s in r.steps if s.status == "ok"}
    assert {"stereo", "register", "plant", "panel", "brf", "organs", "traits"} <= steps
    for cid in _canopy(folder):
        frame = json.loads((summary.output_dir / "captures" / cid / "frame.json").read_text())
        assert frame["reference"] == "ms800"
        assert frame["band_nm"] == [490, 550, 680, 720, 800, 900]
    # the RGB images of this tiny campaign (128 px wide) are far too coarse for the ear
    # detector: the step says so instead of counting leaves as ears
    ears = con.execute("SELECT capture_id, reason, message FROM qc WHERE step = 'ears'").df()
    assert set(_canopy(folder)) <= set(ears.capture_id), ears
    assert set(ears.reason) == {"ear_resolution_too_low"}, ears
    assert ears.message.str.contains("max_ground_sampling_mm").all()
    assert "ear_count" not in set(pd.read_parquet(summary.output_dir / "traits.parquet").trait)
    # one qc row per problem, each with a sentence, not its code repeated
    qc = con.execute("SELECT capture_id, step, reason, message FROM qc").df()
    assert not qc.duplicated(["capture_id", "step", "reason"]).any(), qc
    slaves = qc[qc.reason.str.startswith("registration")].reason.str.split(":").str[-1]
    assert not pd.concat([qc.capture_id, slaves], axis=1).dropna().duplicated().any(), qc
    brf = qc[qc.step == "brf"]
    assert (brf.message != brf.reason).all(), brf


@pytest.mark.slow
def test_image_reflectance_matches_truth(run):
    folder, summary = run
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    for cid in _canopy(folder):
        truth = json.loads((folder / "truth" / cid / "summary.json").read_text())
        t = traits[(traits.capture_id == cid) & (traits.organ == "image")].set_index("trait")
        # The master band is not resampled: its BRF must match the truth closely (2 %).
        # Slave bands are resampled into the master frame; at this tiny test resolution
        # (128 x 102 px) a pixel mixes sunlit leaf and deep shadow, so bilinear resampling
        # raises the median of the dark visible bands by up to ~0.007 absolute: they get an
        # absolute bound, the bright NIR bands a relative one.
        for band, rel, absolute in (
            (800, 0.02, 0.0),
            (900, 0.06, 0.0),
            (720, 0.10, 0.0),
            (490, 0.0, 0.008),
            (550, 0.0, 0.03),
            (680, 0.0, 0.008),
        ):
            measured, true = t.loc[f"brf_{band}", "value"], truth["brf"][str(band)]["image"]
            assert abs(measured - true) <= max(rel * true, absolute), (band, measured, true)
        ndvi = t.loc["ndvi", "value"]
        assert ndvi == pytest.approx(truth["indices"]["image"]["ndvi"], abs=0.05)


@pytest.mark.slow
def test_registration_and_masks_are_consistent(run):
    folder, summary = run
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    for cid in _canopy(folder):
        t = traits[traits.capture_id == cid].set_index(["organ", "trait"])
        # 900 nm plant pixels that are not plant at 800 nm (plant-mask error,
        # docs/methods/registration.md#plant-mask-error): thesis 7-12 %
        assert t.loc[("plant", "plant_mask_error"), "value"] < 10.0
        truth = json.loads((folder / "truth" / cid / "summary.json").read_text())
        assert t.loc[("image", "plant_ratio"), "value"] == pytest.approx(
            truth["ratio_plant"], abs=0.12
        )
        # every raster of the capture is in the frame of frame.json (the cropped master)
        folder_c = summary.output_dir / "captures" / cid
        x0, y0, x1, y1 = json.loads((folder_c / "frame.json").read_text())["crop"]
        for name in (
            "labels",
            "sunlit",
            "damage",
            "brf",
            "aligned_ms900",
            "aligned_thermal",
            "depth",
            "height",
        ):
            shape = tifffile.imread(folder_c / f"{name}.tif").shape
            assert (y1 - y0, x1 - x0) in (shape[:2], shape[-2:]), (name, shape)


@pytest.mark.slow
def test_a_blurred_slave_is_flagged_once_and_the_others_register(tmp_path):
    """A slave that cannot be registered gets one qc row (code and reason), not two."""
    import cv2

    from phenofuse.io.images import read_image, write_tiff

    campaign = _heading_campaign(tmp_path / "campaign")
    cid = _canopy(campaign.parent)[0]
    path = next((campaign.parent / "images").rglob(f"{cid}_ms490.tif"))
    img = read_image(path).astype(np.float32)
    write_tiff(path, cv2.GaussianBlur(img, (0, 0), 25).astype(np.uint16))
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    con = duckdb.connect(str(summary.output_dir / "results.duckdb"), read_only=True)
    qc = con.execute(
        f"SELECT reason, message FROM qc WHERE capture_id = '{cid}' AND step = 'register'"
    ).df()
    rows = qc[qc.reason.str.endswith(":ms490")]
    assert list(rows.reason) == ["registration_flagged:ms490"], qc
    assert rows.message.iloc[0].startswith("ms490: blurred"), qc
    assert not qc.reason.str.endswith(":ms900").any(), qc  # the others still register
    folder = summary.output_dir / "captures" / cid
    assert not (folder / "aligned_ms490.tif").exists()
    assert (folder / "aligned_ms900.tif").exists()
