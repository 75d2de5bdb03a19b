"""End to end on the digital twin: simulate a small campaign, run every step, compare with truth.

Stage accuracy is tested (tighter) by each stage's own tests; here the point is that the
stages are wired correctly: frames, units, band order, the panel correction, the registration
crop — a mistake in any of them moves these numbers far outside the tolerances.

Seeds. The truth comparisons run at seeds 1, 2 and 3 (a tolerance met at one seed only is not
met): each seed is a new scene, ILS calibration error and pair of hand-held panel poses, one
plot at 10 % size (~10 s to simulate and run on 2 cores). The wiring checks
(:func:`test_every_step_runs`) and the blurred-slave test stay at seed 1: they do not depend
on the draw.

The truth of an image BRF is that of the scene in the output frame
(:func:`phenofuse.simulate.truth.frame_brf`: the registration crop, not each camera's whole
image), divided by the placement factor of the panels the BRF was referenced to
(:func:`phenofuse.simulate.truth.panel_placement`): the thesis' per-date correction divides
every BRF of the date by the reference target's BRF, so a panel held 2° off level under a
sun at 41° zenith moves every BRF by 1-3 % (``cos i / cos z`` of its direct beam), which no
pipeline can undo without knowing the rig's heading (docs/methods/radiometry.md, "Panel
placement"). The tolerances stay those of the radiometric chain.
"""

from __future__ import annotations

import json
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pytest
import tifffile

from phenofuse.pipeline.runner import run_campaign
from phenofuse.simulate import simulate_campaign
from phenofuse.simulate.truth import frame_brf, panel_placement

#: Seeds of the truth comparisons (module docstring).
SEEDS = (1, 2, 3)


def _heading_campaign(folder, seed: int = 1, rig: str = "thesis", scale: float = 0.1):
    """The tiny BBCH 65 campaign of these tests (one plot, every sensor, 10 % size)."""
    return simulate_campaign(
        folder,
        "small",
        seed=seed,
        rig=rig,
        resolution_scale=scale,
        captures_per_plot=1,
        stages_bbch=[65.0],
        treatments=[[60, 60, 60]],
        fungicide=["32-39-65"],
        cloudiness_per_date=[0.0],
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``runs(seed)`` -> (campaign folder, run summary); each seed simulated and run once."""
    cache: dict = {}

    def get(seed: int):
        if seed not in cache:
            folder = tmp_path_factory.mktemp(f"sim{seed}") / "campaign"
            campaign = _heading_campaign(folder, seed)
            summary = run_campaign(campaign, workers=1, progress=False, report=False)
            cache[seed] = (folder, summary)
        return cache[seed]

    return get


@pytest.fixture(scope="module")
def run(runs):
    return runs(1)


def _canopy(folder):
    captures = pd.read_csv(folder / "captures.csv", dtype=str, keep_default_na=False)
    return captures[captures.kind == "canopy"].capture_id.tolist()


def _panels(folder) -> list[str]:
    """Panel capture ids in time order (these campaigns have one date)."""
    captures = pd.read_csv(folder / "captures.csv", dtype=str, keep_default_na=False)
    panels = captures[captures.kind == "panel"].sort_values("time")
    return panels.capture_id.tolist()


def expected_image_brf(folder, summary, cid) -> dict[float, float]:
    """Band (nm) -> the image BRF the thesis' panel method gives with exact measurements:
    the truth over the output frame divided by the placement factor of the panel captures
    the BRF step referenced this band to (its ``panel_correction.used`` record: the date's
    first, last or both; the nearest that measured the band when the irradiance itself came
    from a panel). A band left uncorrected keeps the date's ILS calibration error."""
    out = summary.output_dir / "captures" / cid
    frame = json.loads((out / "frame.json").read_text())
    meta = json.loads((out / ".steps" / "brf.json").read_text())["meta"]
    truth = frame_brf(folder / "truth" / cid, frame["crop"], frame["bands"])
    panels = _panels(folder)
    if meta["irradiance_source"] == "panel":
        brf = json.loads((out / ".steps" / "brf.json").read_text())
        flag = next(
            q["code"] for q in brf["qc"] if q["code"].startswith("ils_missing:panel_irradiance:")
        )
        ids = flag.rsplit(":", 1)[1].split("+")  # nearest first
        measured = {
            pid: json.loads(
                (summary.output_dir / "captures" / pid / ".steps" / "panel.json").read_text()
            )["meta"]["target_dn"]
            for pid in ids
        }
        used = {n: [next(p for p in ids if n in measured[p])] for n in frame["bands"]}
        miscalibration = 1.0
    else:
        record = (meta.get("panel_correction") or {}).get("used") or {}
        which = {"start": panels[:1], "end": panels[-1:], "mean": [panels[0], panels[-1]]}
        used = {n: which[record[n]] for n in frame["bands"] if n in record}
        ils = json.loads((folder / "truth" / "campaign.json").read_text())["ils_miscalibration"]
        miscalibration = float(next(iter(ils.values())))
    expected = {}
    for name, nm in zip(frame["bands"], frame["band_nm"], strict=True):
        if name in used:
            factor = np.mean([panel_placement(folder / "truth" / p, nm) for p in used[name]])
        else:  # no panel correction: the ILS calibration error stays
            factor = miscalibration
        expected[nm] = truth[name] / float(factor)
    return expected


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


#: Band -> (relative, absolute) tolerance of the image BRF.  The master band is not
#: resampled (2 %); the slave bands are resampled into the master frame by nearest neighbour
#: (docs/methods/registration.md#master-and-slaves) and carry the registration's error on a
#: 128 x 102 px image where a pixel mixes sunlit leaf and deep shadow: the bright NIR bands a
#: relative bound, the dark visible bands an absolute one.
BRF_TOLERANCE = {
    800: (0.02, 0.0),
    900: (0.06, 0.0),
    720: (0.10, 0.0),
    490: (0.0, 0.008),
    550: (0.0, 0.03),
    680: (0.0, 0.008),
}


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_image_reflectance_matches_truth(runs, seed):
    folder, summary = runs(seed)
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    for cid in _canopy(folder):
        truth = json.loads((folder / "truth" / cid / "summary.json").read_text())
        t = traits[(traits.capture_id == cid) & (traits.organ == "image")].set_index("trait")
        expected = expected_image_brf(folder, summary, cid)
        for band, (rel, absolute) in BRF_TOLERANCE.items():
            measured, true = t.loc[f"brf_{band}", "value"], expected[band]
            assert abs(measured - true) <= max(rel * true, absolute), (band, measured, true)
        ndvi = t.loc["ndvi", "value"]
        assert ndvi == pytest.approx(truth["indices"]["image"]["ndvi"], abs=0.05)


def _parallax_floor(truth: Path) -> float:
    """Plant-mask error (%) of a perfect registration: ms900's truth labels taken at the true
    master -> ms900 correspondences, against the master's truth labels."""
    master = tifffile.imread(truth / "ms800" / "labels.tif")
    slave = tifffile.imread(truth / "ms900" / "labels.tif")
    x, y = tifffile.imread(truth / "correspondence" / "ms900.tif")
    h, w = slave.shape
    ok = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    seen = slave[np.round(np.where(ok, y, 0)).astype(int), np.round(np.where(ok, x, 0)).astype(int)]
    plant_slave = ok & (seen != 0) & (seen < 5)
    plant_master = (master != 0) & (master < 5)
    return float(100 * np.sum(plant_slave & ~plant_master) / max(np.sum(plant_slave), 1))


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_panel_captures_measure_their_reference_target(runs, seed):
    """The panel step's BRF of the reference target (with the capture's ILS record) equals
    what the target renders, up to the date's ILS calibration error, within 2 % (measured
    0.0-1.2 %): the panel step is not what the placement factor of the truth absorbs."""
    folder, summary = runs(seed)
    ils = json.loads((folder / "truth" / "campaign.json").read_text())["ils_miscalibration"]
    miscalibration = float(next(iter(ils.values())))
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    checked = 0
    for pid in _panels(folder):
        panel = json.loads((folder / "truth" / pid / "summary.json").read_text())["panel"]
        t = traits[traits.capture_id == pid].set_index("trait").value
        for name in (n for n in t.index if n.startswith("panel_brf_")):
            true = panel["targets"][name.removeprefix("panel_brf_")]["dark_grey"]["brf"]
            assert t[name] * miscalibration == pytest.approx(true, rel=0.02), (pid, name)
            checked += 1
    assert checked >= 8  # 2 panel captures x 6 bands, less the odd band the marker is lost in


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_registration_and_masks_are_consistent(runs, seed):
    folder, summary = runs(seed)
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    for cid in _canopy(folder):
        t = traits[traits.capture_id == cid].set_index(["organ", "trait"])
        # 900 nm plant pixels that are not plant at 800 nm (plant-mask error,
        # docs/methods/registration.md#plant-mask-error): thesis 7-12 %. Part of it is no
        # registration error: the ms900 lens, 35 mm from ms800, sees the soil through the
        # canopy's gaps past other leaves, so that even with the true correspondences some
        # master soil pixels are leaf at 900 nm (the parallax floor, from the truth files).
        # With the field-like gap fraction (8-11 % soil in the image at BBCH 65) the floor
        # is 4.6-7.9 % and the total 9.7-12.2 % (seeds 1-3; the former, too opaque canopy
        # gave 0.7-2.4 % and 4.1-7.5 %): the registration's own share, the total minus the
        # floor, stayed 1.8-5.2 points (3.4-5.1 before), and that is what is bounded
        pme = t.loc[("plant", "plant_mask_error"), "value"]
        assert pme - _parallax_floor(folder / "truth" / cid) < 7.0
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
