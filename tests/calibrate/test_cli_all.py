"""``phenofuse calibrate all`` on a reduced calibration preset, against the simulator's truth.

The set, rendered once for the module: chessboards of ms800 (the master) and ms490 and of
the stereo pair, 15 views each (the fewest at which ms800's focal length comes within
0.2 %: 10-14 views leave it 0.23-0.26 % off), the pair with the preset's 2 x 2 area
sampling (one ray per pixel biases its focal lengths by +0.19 to +0.26 % at 18 views, and
the poses' axial positions by 2.7 mm with them); the facing heated-disk series at 6
distances (1.0-2.2 m), 10 tilted disk views of the thermal camera, one grey-card view per
RGB camera and 3 panel exposures. Measured on 2 cores shared with another job (load 5-6):
render 136 s (123 s CPU, about half of it the pair's chessboards), calibrate all 28 s,
the module 175 s. The run starts from a rig.toml whose focal lengths are 3 % off,
principal points at the image centre and slave poses zero for the cameras the set
calibrates; the other multispectral cameras (no chessboard rendered for them) keep their
true intrinsics and start from zero poses too: every slave's pose is checked. A campaign
run with the calibrated rig is compared with the run with the true rig.
"""

from __future__ import annotations

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from phenofuse.calibrate.poses import rotation_angle_deg
from phenofuse.cli import app
from phenofuse.geometry import rotation_matrix

# the module renders a reduced calibration preset (~2.5 min on 2 shared cores), opens Chromium
pytestmark = pytest.mark.slow

runner = CliRunner()

CHESSBOARD_CAMERAS = ["ms800", "ms490", "rgb_left", "rgb_right"]
DISTANCES = [1.0, 1.24, 1.48, 1.72, 1.96, 2.2]
#: Cameras whose intrinsics and pose the set calibrates.
CALIBRATED = ["ms490", "rgb_left", "rgb_right", "thermal"]


def _report_conftest():
    """tests/report/conftest.py (its headless-Chromium fixtures), imported by path."""
    path = Path(__file__).parents[1] / "report" / "conftest.py"
    spec = importlib.util.spec_from_file_location("_report_conftest_for_calibrate", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_browser_fixtures = _report_conftest()
browser = _browser_fixtures.browser
open_page = _browser_fixtures.open_page


@pytest.fixture(scope="module")
def preset(tmp_path_factory):
    """``(root, truth)``: the rendered set and its ``truth/calibration.json``."""
    from phenofuse.simulate import simulate_campaign

    root = tmp_path_factory.mktemp("calibrate_all")
    simulate_campaign(
        root,
        preset="calibration",
        seed=0,
        calibration__chessboard_cameras=CHESSBOARD_CAMERAS,
        calibration__chessboard_views=15,
        calibration__chessboard_supersample={"ms": 2, "rgb": 2},
        calibration__disk_distances_m=DISTANCES,
        calibration__disk_tilted_views=10,
        calibration__grey_card_views=1,
        calibration__response_exposures=3,
    )
    return root, json.loads((root / "truth" / "calibration.json").read_text())


def perturbed_rig(root: Path, dest: Path) -> Path:
    """The preset's rig.toml with every fx, fy of the cameras the set calibrates 3 % too
    long and their principal points at the image centre, and every slave's pose zero,
    written to ``dest``."""
    rig = tomllib.loads((root / "rig.toml").read_text())
    for name, cam in rig["cameras"].items():
        if name in CHESSBOARD_CAMERAS or name == "thermal":
            cam["fx"] *= 1.03
            cam["fy"] *= 1.03
            cam["cx"], cam["cy"] = cam["width"] / 2, cam["height"] / 2
        if name != rig["master"]:
            cam["position_mm"] = [0.0, 0.0, 0.0]
            cam["rotation_deg"] = [0.0, 0.0, 0.0]
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(tomli_w.dumps(rig))
    return dest


def _backups(rig: Path) -> list[Path]:
    return sorted(rig.parent.glob(f"{rig.name}.20*.bak"))


@pytest.fixture(scope="module")
def calibrated(preset, tmp_path_factory):
    """``calibrate all`` run once through the CLI: ``(result, rig path, start text)``."""
    root, _ = preset
    rig = perturbed_rig(root, tmp_path_factory.mktemp("calibrate_all_rig") / "work.toml")
    start = rig.read_text()
    res = runner.invoke(app, ["calibrate", "all", str(root / "calibration"), "--rig", str(rig)])
    return res, rig, start


def test_runs_every_step_and_writes_once(calibrated):
    res, rig, start = calibrated
    assert res.exit_code == 0, res.output
    for step in (
        "intrinsics ms490",
        "intrinsics ms800",
        "thermal intrinsics thermal",
        "stereo",
        "poses",
        "ddtm",
        "response",
        "white-balance rgb_left",
        "white-balance rgb_right",
    ):
        assert f"] {step}: " in res.output, step
    assert "steps: 9 done" in res.output
    # one write, the previous version kept in a dated backup (the first one: another test
    # runs a second time on this rig)
    assert _backups(rig)[0].read_text() == start
    out = tomllib.loads(rig.read_text())
    assert out["ddtm"] == "ddtm.json" and (rig.parent / "ddtm_errors.csv").is_file()
    ddtm = json.loads((rig.parent / "ddtm.json").read_text())
    assert set(ddtm["slaves"]) == set(out["cameras"]) - {"ms800"}
    before = tomllib.loads(start)
    for cam in ("ms490", "ms800"):
        assert (
            out["cameras"][cam]["response_coefficients"]
            != (before["cameras"][cam]["response_coefficients"])
        )
    # the preset's card under its light: 0.84172 / 0.82539 (truth/calibration.json)
    for cam in ("rgb_left", "rgb_right"):
        assert out["cameras"][cam]["channel_gains"] == pytest.approx(
            [0.8417, 1.0, 0.8254], abs=5e-4
        )


def test_intrinsics_against_truth(calibrated, preset):
    _, rig, _ = calibrated
    truth = preset[1]["rig"]["cameras"]
    cams = tomllib.loads(rig.read_text())["cameras"]
    for name in ("ms800", "ms490", "rgb_left", "rgb_right"):
        got, true = cams[name], truth[name]
        for k in ("fx", "fy"):
            assert got[k] == pytest.approx(true[k], rel=0.002), (name, k)
        for k in ("cx", "cy"):
            assert got[k] == pytest.approx(true[k], abs=2.0), (name, k)
    assert cams["thermal"]["fx"] == pytest.approx(truth["thermal"]["fx"], rel=0.01)


def test_poses_and_baseline_against_truth(calibrated, preset):
    _, rig, _ = calibrated
    truth = preset[1]["rig"]["cameras"]
    cams = tomllib.loads(rig.read_text())["cameras"]
    for name in sorted(set(cams) - {"ms800"}):  # every slave
        got, true = cams[name], truth[name]
        d = np.subtract(got["position_mm"], true["position_mm"])
        assert np.all(np.abs(d[:2]) <= 1.0), (name, d)  # across the optical axis
        assert abs(d[2]) <= 3.0, (name, d)  # along it
        R = rotation_matrix(got["rotation_deg"]) @ rotation_matrix(true["rotation_deg"]).T
        assert rotation_angle_deg(R) <= 0.2, (name, got["rotation_deg"], true["rotation_deg"])
    # the fits' standard deviations travel with the poses (the right camera is placed from
    # the stereo pair: its disk fit's are not its pose's)
    assert 0 < max(cams["ms490"]["position_sd_mm"]) < 1.0
    assert 0 < max(cams["thermal"]["rotation_sd_deg"]) < 0.1
    assert "position_sd_mm" not in cams["rgb_right"]
    base = np.linalg.norm(
        np.subtract(cams["rgb_right"]["position_mm"], cams["rgb_left"]["position_mm"])
    )
    true_base = np.linalg.norm(
        np.subtract(truth["rgb_right"]["position_mm"], truth["rgb_left"]["position_mm"])
    )
    assert base == pytest.approx(true_base, rel=0.002)


def _index_copy(root: Path, folder: Path, keep) -> Path:
    """A calibration folder whose index.csv lists the rows ``keep(df)`` of the preset's,
    with absolute paths (no captures.csv beside it: no response step)."""
    df = pd.read_csv(root / "calibration" / "index.csv", dtype=str, keep_default_na=False)
    df = df[keep(df)].copy()
    df["path"] = [str(root / p) for p in df["path"]]
    cal = folder / "calibration"
    cal.mkdir(parents=True)
    df.to_csv(cal / "index.csv", index=False)
    return cal


def test_second_run_adds_a_second_dated_backup(calibrated, preset, tmp_path):
    _, rig, _ = calibrated
    root = preset[0]
    cal = _index_copy(root, tmp_path, lambda df: df["set"] == "grey_card")
    first = rig.read_text()
    old = {b: b.read_text() for b in _backups(rig)}
    assert old, "the first run kept no dated backup"
    report = tmp_path / "r.html"
    res = runner.invoke(
        app, ["calibrate", "all", str(cal), "--rig", str(rig), "--report", str(report)]
    )
    assert res.exit_code == 0, res.output
    assert "stereo: skipped" in res.output and "response: skipped" in res.output
    backups = _backups(rig)
    assert len(backups) == len(old) + 1
    assert all(b.read_text() == text for b, text in old.items())  # never overwritten
    (new,) = [b for b in backups if b not in old]
    assert new.read_text() == first and report.is_file()


def test_refused_step_exits_2_and_writes_nothing(preset, tmp_path):
    root = preset[0]
    rig = perturbed_rig(root, tmp_path / "rig" / "work.toml")
    before = rig.read_text()
    two = {"1.0", "2.2"}
    cal = _index_copy(
        root, tmp_path, lambda df: (df["set"] == "disks") & df["distance_m"].isin(two)
    )
    res = runner.invoke(app, ["calibrate", "all", str(cal), "--rig", str(rig)])
    assert res.exit_code == 2, res.output
    assert "error: step 'poses' refused" in res.output
    assert "4 needed" in res.output  # the rule
    assert "fix: the heated-disk plate facing the rig (index set disks) at 4 or more" in res.output
    assert "ddtm: not run" in res.output
    assert "nothing written" in res.output
    assert rig.read_text() == before
    assert sorted(p.name for p in rig.parent.iterdir()) == ["work.toml"]


def test_keep_going_writes_the_rest_and_exits_1(preset, tmp_path):
    root = preset[0]
    rig = perturbed_rig(root, tmp_path / "rig" / "work.toml")
    two = {"1.0", "2.2"}
    cal = _index_copy(
        root,
        tmp_path,
        lambda df: (
            (df["set"] == "grey_card") | ((df["set"] == "disks") & df["distance_m"].isin(two))
        ),
    )
    res = runner.invoke(app, ["calibrate", "all", str(cal), "--rig", str(rig), "--keep-going"])
    assert res.exit_code == 1, res.output
    assert "REFUSED (poses)" in res.output and "REFUSED (ddtm)" in res.output
    assert "need homographies at >= 5 distances, got 2" in res.output
    out = tomllib.loads(rig.read_text())
    assert out["cameras"]["rgb_left"]["channel_gains"] == pytest.approx(
        [0.8417, 1.0, 0.8254], abs=5e-4
    )
    assert out["cameras"]["ms490"]["position_mm"] == [0.0, 0.0, 0.0]  # refused: unchanged
    assert "ddtm" not in out and len(_backups(rig)) == 1
    assert (rig.parent / "calibration_report.html").is_file()


def test_report_opens_with_every_image(calibrated, open_page):
    res, rig, _ = calibrated
    report = rig.parent / "calibration_report.html"
    assert f"report: {report}" in res.output
    page = open_page(report)
    imgs = page.execute_script(
        "return Array.from(document.images).map(function (i) {"
        " return [i.alt, i.complete, i.naturalWidth]; });"
    )
    # per camera: reprojection (intrinsics or stereo) and pose charts; DDTM per slave (8),
    # the response curves, one card thumbnail per RGB camera
    assert len(imgs) >= 20, imgs
    assert all(ok and w > 0 for _, ok, w in imgs), [i for i in imgs if not i[2]]
    alts = " ".join(a for a, _, _ in imgs)
    for what in (
        "ms490 reprojection error per view",
        "thermal reprojection error per view",
        "rgb_right stereo reprojection error per pair",
        "ms490 pose fit error per view",
        "DDTM error per distance thermal",
        "response curves with their samples",
        "grey card region card_00_rgb_left.tif",
    ):
        assert what in alts, what
    text = page.find_element("tag name", "body").text
    # the second pass's dropped view is named; thresholds stated and applied
    assert "ms_view_05_ms800.tif" in text
    assert "<= 0.5 px" in text and ">= 0.999" in text and "pass" in text
    values = page.find_element("id", "values-ms490").text
    assert "fx" in values and "position z" in values and "rotation x" in values


@pytest.fixture(scope="module")
def campaign_runs(calibrated, tmp_path_factory):
    """A small campaign (one plot at BBCH 32 and 65, panels at start and end) of the same
    rig, run with its true rig.toml and with the calibrated one: per run, the traits."""
    import shutil

    from phenofuse.pipeline.runner import run_campaign
    from phenofuse.simulate import simulate_campaign

    _, rig, _ = calibrated
    base = tmp_path_factory.mktemp("calibrated_campaign")
    simulate_campaign(
        base / "true", "small", seed=1, captures_per_plot=1, stages_bbch=[32.0, 65.0],
        treatments=[[60, 60, 60]], fungicide=["32-39-65"],
    )  # fmt: skip
    shutil.copytree(base / "true", base / "calibrated")
    shutil.copy(rig, base / "calibrated" / "rig.toml")
    shutil.copy(rig.parent / "ddtm.json", base / "calibrated" / "ddtm.json")
    out = {}
    for name in ("true", "calibrated"):
        run_campaign(base / name / "campaign.toml", workers=1, progress=False, report=False,
                     analyse=False)  # fmt: skip
        t = pd.read_parquet(base / name / "results" / "traits.parquet")
        out[name] = t.set_index(["capture_id", "organ", "trait"])["value"]
    return out


def test_calibrated_rig_gives_the_true_rigs_campaign_results(campaign_runs):
    """Plant NDVI within 0.005 and the plant-mask error within 2 points of the run with the
    true rig (issue: with nominal poses the ms900 mask disagreement went 34 -> 65 % at BBCH
    32 and NDVI moved by 0.018)."""
    true, cal = campaign_runs["true"], campaign_runs["calibrated"]
    ndvi = true.xs(("plant", "ndvi"), level=("organ", "trait"))
    assert len(ndvi) == 2 and ndvi.notna().all()
    for cid in ndvi.index:
        d_ndvi = cal[(cid, "plant", "ndvi")] - true[(cid, "plant", "ndvi")]
        d_mask = cal[(cid, "plant", "plant_mask_error")] - true[(cid, "plant", "plant_mask_error")]
        print(cid, "ndvi", true[(cid, "plant", "ndvi")], d_ndvi, "mask error",
              true[(cid, "plant", "plant_mask_error")], d_mask)  # fmt: skip
        assert abs(d_ndvi) <= 0.005, (cid, d_ndvi)
        assert abs(d_mask) <= 2.0, (cid, d_mask)
