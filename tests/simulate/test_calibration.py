"""The calibration preset: chessboards OpenCV can find, warm disks, a response series."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest
import tifffile

from phenofuse.simulate import simulate_campaign


@pytest.fixture(scope="module")
def calib(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    simulate_campaign(
        out,
        preset="calibration",
        seed=1,
        chessboard_views=1,
        disk_distances_m=[1.0, 2.2],
        response_exposures=4,
        resolution_scale=0.2,
    )
    return out


@pytest.mark.slow
def test_chessboard_corners_at_truth(calib):
    idx = pd.read_csv(calib / "calibration" / "index.csv")
    truth = json.loads((calib / "truth" / "calibration.json").read_text())
    rows = idx[idx["set"] == "chessboard_ms"]
    assert len(rows) == 6
    found = 0
    for _, r in rows.iterrows():
        img = tifffile.imread(calib / r["path"]).astype(float)
        ok, corners = cv2.findChessboardCorners((img / img.max() * 255).astype(np.uint8), (9, 6))
        if not ok:  # quarter-resolution boards are small; OpenCV may miss a tilted one
            continue
        found += 1
        rec = next(
            t
            for t in truth["chessboard"]
            if t["set"] == "ms" and t["view"] == r["view"] and r["camera"] in t["image_points"]
        )
        tp = np.array(rec["image_points"][r["camera"]])
        d = np.linalg.norm(corners.reshape(-1, 1, 2) - tp[None], axis=2).min(1)
        # unrefined corners (2 x 2 rays per pixel): within a pixel of the projection
        assert np.median(d) < 1.0
    assert found >= 4


@pytest.mark.slow
def test_disks_warm_in_thermal(calib):
    img = tifffile.imread(calib / "calibration" / "disks" / "d1.00_thermal.tif")
    assert img.max() > 35 and np.percentile(img, 50) < 25  # 45 °C disks, cold plate / soil


@pytest.mark.slow
def test_response_series_scales_with_exposure(calib):
    caps = pd.read_csv(calib / "captures.csv", keep_default_na=False)
    assert (caps["kind"] == "panel").all() and len(caps) == 4
    t = caps["exposure_ms800"].astype(float).values
    med = [np.median(tifffile.imread(calib / p)) for p in caps["ms800"]]
    assert np.all(np.diff(t) > 0) and np.all(np.diff(med) >= 0)


def test_board_poses_cover_the_image_with_tilted_boards():
    """The preset's views: every board whole in its camera, tilted 20-40° about x and y,
    centres reaching the image corners, several distances (no rendering)."""
    from phenofuse.config import RigConfig
    from phenofuse.geometry import PinholeCamera, rotation_matrix
    from phenofuse.simulate.calibration import _board_outline_mm, board_poses
    from phenofuse.simulate.rig import thesis_rig_dict

    rig = RigConfig.model_validate(thesis_rig_dict(0.25))
    cam = PinholeCamera.from_config("ms800", rig.cameras["ms800"])
    outline = _board_outline_mm(9, 6, 24.0)
    poses = board_poses(
        [cam], outline, 18, [0.42, 0.55, 0.7], [20.0, 40.0], 0.03, np.random.default_rng(0)
    )
    assert len(poses) == 18
    mid = outline.mean(0)
    local = np.column_stack([(outline - mid) / 1000.0, np.zeros(4)])
    centres, depths = [], []
    for rot, centre in poses:
        assert 20 <= abs(rot[0]) <= 40 and 20 <= abs(rot[1]) <= 40 and abs(rot[2]) <= 15
        uv = cam.project(local @ rotation_matrix(rot).T + centre, distort=False)
        assert uv.min() >= 0 and uv[:, 0].max() < 320 and uv[:, 1].max() < 256
        centres.append(cam.project(centre[None], distort=False)[0])
        depths.append(centre[2])
    c = np.array(centres)
    # board centres spread over the image: all four quadrants, well off the centre
    quads = {(bool(x > 159.5), bool(y > 127.5)) for x, y in c}
    assert len(quads) == 4
    assert np.ptp(c[:, 0]) > 0.3 * 320 and np.ptp(c[:, 1]) > 0.3 * 256
    # both tilt signs about both axes; at least three distinct distances
    signs = {(np.sign(r[0]), np.sign(r[1])) for r, _ in poses}
    assert len(signs) == 4
    assert np.ptp(depths) > 0.15
