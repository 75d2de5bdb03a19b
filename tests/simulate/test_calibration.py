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
        tp = np.array(
            next(t for t in truth["chessboard"] if t["set"] == "ms")["image_points"][r["camera"]]
        )
        d = np.linalg.norm(corners.reshape(-1, 1, 2) - tp[None], axis=2).min(1)
        # unrefined corners on 1-ray-per-pixel renders: within a pixel of the projection
        assert np.median(d) < 1.0
    assert found >= 4


def test_disks_warm_in_thermal(calib):
    img = tifffile.imread(calib / "calibration" / "disks" / "d1.00_thermal.tif")
    assert img.max() > 35 and np.percentile(img, 50) < 25  # 45 °C disks, cold plate / soil


def test_response_series_scales_with_exposure(calib):
    caps = pd.read_csv(calib / "captures.csv", keep_default_na=False)
    assert (caps["kind"] == "panel").all() and len(caps) == 4
    t = caps["exposure_ms800"].astype(float).values
    med = [np.median(tifffile.imread(calib / p)) for p in caps["ms800"]]
    assert np.all(np.diff(t) > 0) and np.all(np.diff(med) >= 0)
