"""The campaign runner: bad inputs, caching, kill/resume, Dask, step selection."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pytest

from phenofuse.examples import tiny_campaign
from phenofuse.io.images import write_tiff
from phenofuse.pipeline.runner import CampaignInvalid, run_campaign


def _traits(out: Path) -> pd.DataFrame:
    return (
        pd.read_parquet(out / "traits.parquet")
        .sort_values(["capture_id", "organ", "trait"])
        .reset_index(drop=True)
    )


def _edit_manifest(campaign: Path, capture_id: str, column: str, value: str) -> None:
    df = pd.read_csv(campaign.parent / "captures.csv", dtype=str, keep_default_na=False)
    df.loc[df.capture_id == capture_id, column] = value
    df.to_csv(campaign.parent / "captures.csv", index=False)


@pytest.fixture
def campaign10(tmp_path) -> Path:
    return tiny_campaign(tmp_path / "c10", n_captures=10, n_plots=5, seed=3)


@pytest.mark.slow
def test_bad_inputs_are_flagged_and_the_rest_completes(campaign10):
    root = campaign10.parent
    (root / "images" / "C003_ms800.tif").write_bytes(b"II*\x00 this is not a tiff")  # corrupt
    (root / "images" / "C005_rgb_left.tif").unlink()  # missing sensor file
    write_tiff(root / "images" / "C007_ms800.tif", np.zeros((128, 160), np.uint16))  # black
    _edit_manifest(campaign10, "C009", "ms800", "")  # RGB pair only (2018 set-up)
    summary = run_campaign(campaign10, workers=1, progress=False)
    out = summary.output_dir
    assert summary.n_captures == 10
    con = duckdb.connect(str(out / "results.duckdb"), read_only=True)
    caps = con.execute("SELECT capture_id, status, qc FROM captures ORDER BY 1").df()
    assert len(caps) == 10
    status = dict(zip(caps.capture_id, caps.status, strict=True))
    # no master image: no BRF, no per-organ traits; no left image: no stereo. The rest is
    # made: "partial"
    assert status.pop("C003") == status.pop("C005") == status.pop("C007") == "partial"
    assert set(status.values()) == {"ok"}, status
    input_flags = {
        cid: {r for r in reasons.split(";") if r.startswith(("unreadable", "missing", "black"))}
        for cid, reasons in zip(caps.capture_id, caps.qc, strict=True)
    }
    assert input_flags.pop("C003") == {"unreadable:ms800"}
    assert input_flags.pop("C005") == {"missing:rgb_left"}
    assert input_flags.pop("C007") == {"black:ms800"}
    assert all(not f for f in input_flags.values()), input_flags
    qc = con.execute("SELECT * FROM qc WHERE capture_id = 'C003'").df()
    message = qc[qc.reason == "unreadable:ms800"].message.iloc[0]
    assert "C003_ms800.tif" in message  # the message names the file
    traits = _traits(out)
    pr = traits[traits.trait == "plant_ratio"].set_index("capture_id")
    assert len(pr) == 10  # nothing lost: every capture degraded to what it still has
    assert pr.loc["C003", "qc"] == "unreadable:ms800"
    assert pr.loc["C009", "method"].startswith("excess_red_lt")  # RGB-only capture
    assert pr.loc["C001", "method"].startswith("nir_first_histogram_minimum")
    # accuracy against the truth of the synthetic scene (noise-free contrast: ~exact)
    truth = pd.read_csv(campaign10.parent / "truth" / "plant_ratio.csv").set_index("capture_id")
    err = (pr["value"] - truth["plant_ratio"]).abs()
    assert err.max() < 0.01, err
    assert "green_ratio" not in set(traits[traits.capture_id == "C005"].trait)
    # per-capture rasters and frame
    frame = json.loads((out / "captures" / "C009" / "frame.json").read_text())
    assert frame == {"reference": "rgb_left", "crop": [0, 0, 160, 128]}
    assert (out / "captures" / "C001" / "labels.tif").is_file()
    csv = pd.read_csv(out / "traits.csv", keep_default_na=False)
    assert list(csv.columns[:8]) == [
        "capture_id",
        "plot_id",
        "time",
        "organ",
        "trait",
        "value",
        "unit",
        "qc",
    ]
    assert len(csv) == len(traits)


@pytest.mark.slow
def test_a_capture_with_no_usable_sensor_fails_alone(campaign10):
    root = campaign10.parent
    (root / "images" / "C002_ms800.tif").write_bytes(b"garbage")
    (root / "images" / "C002_rgb_left.tif").write_bytes(b"garbage")
    summary = run_campaign(campaign10, workers=1, progress=False)
    assert summary.status_counts == {"ok": 9, "failed": 1}  # nothing usable in C002 at all
    assert "C002" not in set(_traits(summary.output_dir).capture_id)


@pytest.mark.slow
def test_rerun_uses_the_cache_and_force_recomputes(campaign10):
    first = run_campaign(campaign10, workers=1, progress=False)
    n_steps = first.step_counts["computed"] // 10  # steps each capture runs
    assert n_steps >= 4 and first.step_counts == {"computed": 10 * n_steps}
    again = run_campaign(campaign10, workers=1, progress=False)
    assert again.step_counts == {"cached": 10 * n_steps}
    pd.testing.assert_frame_equal(_traits(first.output_dir), _traits(again.output_dir))
    forced = run_campaign(campaign10, workers=1, progress=False, force=True, only=["plant"])
    # plant recomputed; the organs step uses its product: its key is unchanged (same inputs)
    assert forced.step_counts == {"computed": 10, "cached": 10 * (n_steps - 1)}
    # a changed parameter invalidates the cache
    text = campaign10.read_text() + "\n[plant]\nexr_threshold = 0.02\n"
    campaign10.write_text(text)
    changed = run_campaign(campaign10, workers=1, progress=False)
    # exr_threshold feeds the plant step, hence organs (uses plant) and traits (needs organs)
    assert changed.step_counts == {"computed": 30, "cached": 10 * (n_steps - 3)}
    # a changed input invalidates only its capture
    write_tiff(
        campaign10.parent / "images" / "C004_ms800.tif",
        np.full((128, 160), 300, np.uint16) + np.eye(128, 160, dtype=np.uint16) * 500,
    )
    one = run_campaign(campaign10, workers=1, progress=False)
    # ... and only the steps that read it (not stereo, which reads the RGB pair)
    recomputed = {s for r in one.results for s in r.computed}
    assert recomputed == {"register", "plant", "brf", "organs", "traits"}
    assert one.step_counts == {"computed": 5, "cached": 10 * n_steps - 5}
    with pytest.raises(KeyError, match="unknown step 'plnt'"):
        run_campaign(campaign10, workers=1, progress=False, only=["plnt"])


def test_invalid_configuration_stops_before_work(campaign10):
    campaign10.write_text(campaign10.read_text().replace("latitude = 50.551", "latitude = 99"))
    with pytest.raises(CampaignInvalid, match="site.latitude"):
        run_campaign(campaign10, workers=1, progress=False)


@pytest.mark.slow
def test_killed_run_resumes_without_recomputing(tmp_path):
    campaign = tiny_campaign(tmp_path / "kill", n_captures=20, n_plots=4, seed=5, size=(256, 320))
    reference = tmp_path / "ref"
    shutil.copytree(campaign.parent, reference)
    log = campaign.parent / "results" / "run.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "phenofuse.cli", "run", str(campaign), "-j", "1", "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    deadline = time.monotonic() + 120
    done = 0
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists():
            done = log.read_text().count('"capture_done"')
            if done >= 5:
                break
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    folder = campaign.parent / "results" / "captures"
    finished_steps = {(p.parent.parent.name, p.stem) for p in folder.glob("*/.steps/*.json")}
    markers = {p.parent.parent.name for p in folder.glob("*/.steps/traits.json")}
    assert 5 <= len(markers) < 20, f"kill came too late or too early ({len(markers)} done)"
    resumed = run_campaign(campaign, workers=1, progress=False)
    recomputed_steps = {(r.capture_id, s) for r in resumed.results for s in r.computed}
    assert not (recomputed_steps & finished_steps), "a finished step was recomputed"
    recomputed = {r.capture_id for r in resumed.results if r.computed}
    assert recomputed == {f"C{i:03d}" for i in range(1, 21)} - markers
    clean = run_campaign(reference / "campaign.toml", workers=1, progress=False)
    pd.testing.assert_frame_equal(_traits(resumed.output_dir), _traits(clean.output_dir))
    # the log of the resumed run says which captures came from the cache
    events = [json.loads(line) for line in log.read_text().splitlines()]
    last_run = events[-1]["run_id"]
    cached = {
        e["capture_id"]
        for e in events
        if e["run_id"] == last_run and e["event"] == "step" and e["cached"]
    }
    assert cached == markers


@pytest.mark.slow
def test_local_pool_and_dask_give_the_same_table(tmp_path):
    from distributed import LocalCluster

    campaign = tiny_campaign(tmp_path / "a", n_captures=8, n_plots=4, seed=9)
    shutil.copytree(campaign.parent, tmp_path / "b")
    local = run_campaign(campaign, workers=2, progress=False)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = run_campaign(
            tmp_path / "b" / "campaign.toml", scheduler=cluster.scheduler_address, progress=False
        )
    assert dask.step_counts == local.step_counts
    pd.testing.assert_frame_equal(_traits(local.output_dir), _traits(dask.output_dir))


def test_the_rgb_camera_registered_is_the_one_rig_toml_names(tmp_path):
    """rig.toml ``rgb`` (default: the stereo left camera) decides which RGB camera is
    registered onto the master, not which is nearer by a hair (calibration moved rgb_right
    0.01 mm nearer and the organ step lost its Excess Red re-test)."""
    import tomllib

    import tomli_w

    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=2)
    rig_path = campaign.parent / "rig.toml"
    rig = tomllib.loads(rig_path.read_text())
    left, right = rig["cameras"]["rgb_left"], rig["cameras"]["rgb_right"]
    # rgb_right made nearer the master than rgb_left
    right["position_mm"] = [0.5 * v for v in left.get("position_mm", [0.0, 0.0, 0.0])]
    rig_path.write_text(tomli_w.dumps(rig))

    def aligned(summary) -> set[str]:
        folder = next((summary.output_dir / "captures").iterdir())
        return {p.stem for p in folder.glob("aligned_rgb_*.tif")}

    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    assert aligned(summary) == {"aligned_rgb_left"}
    rig["rgb"] = "rgb_right"
    rig_path.write_text(tomli_w.dumps(rig))
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    assert aligned(summary) == {"aligned_rgb_right"}
