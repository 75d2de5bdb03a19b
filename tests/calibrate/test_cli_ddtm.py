"""`phenofuse calibrate ddtm` on rendered heated-disk images agrees with the rig geometry."""

from __future__ import annotations

import numpy as np
import pandas as pd
import tifffile
import tomli_w
from typer.testing import CliRunner

from phenofuse.calibrate.cli_ddtm import load_ddtm
from phenofuse.calibrate.ddtm import geometric_ddtm
from phenofuse.calibrate.targets import DiskTarget, render_target
from phenofuse.cli import app
from phenofuse.config import RigConfig
from phenofuse.geometry import rig_cameras

CAMERAS = {
    "ms800": {
        "kind": "mono",
        "width": 320,
        "height": 256,
        "bit_depth": 10,
        "fx": 455.0,
        "fy": 455.0,
        "band_nm": 800,
        "position_mm": [0.0, 0.0, 0.0],
    },
    "ms680": {
        "kind": "mono",
        "width": 320,
        "height": 256,
        "bit_depth": 10,
        "fx": 455.0,
        "fy": 455.0,
        "band_nm": 680,
        "position_mm": [42.0, -18.0, 0.0],
        "rotation_deg": [0.4, -0.6, 0.8],
    },
}


def test_ddtm_from_disks_matches_geometry(tmp_path):
    rig_path = tmp_path / "rig.toml"
    rig_path.write_text(tomli_w.dumps({"master": "ms800", "cameras": CAMERAS}))
    rig = RigConfig.load(rig_path)
    cams = rig_cameras(rig)
    target = DiskTarget()
    px_per_mm = 4.0
    picture, origin_mm = target.image(px_per_mm=px_per_mm)
    w_m, h_m = (x / 1000 for x in target.plate_mm)
    rows = []
    for d in np.round(np.arange(1.0, 2.201, 0.05), 2):  # the thesis series: 1.0-2.2 m
        for name, cam in cams.items():
            # the plate facing the cameras, centred on the master's axis, at distance d
            img = render_target(
                cam,
                picture,
                origin_mm,
                px_per_mm,
                np.eye(3),
                np.array([-w_m / 2, -h_m / 2, d]),
                background=1.0,
            )
            path = tmp_path / f"d{d:.2f}_{name}.tif"
            tifffile.imwrite(path, (img * 1000).astype(np.uint16))
            rows.append({"camera": name, "distance_m": d, "path": path.name})
    pd.DataFrame(rows).to_csv(tmp_path / "index.csv", index=False)
    res = CliRunner().invoke(
        app, ["calibrate", "ddtm", "--index", str(tmp_path / "index.csv"), "--rig", str(rig_path)]
    )
    assert res.exit_code == 0, res.output
    rig = RigConfig.load(rig_path)
    assert rig.ddtm == "ddtm.json" and (tmp_path / "rig.toml.bak").is_file()
    model = load_ddtm(rig)["ms680"]
    # the central half of the frame: where the plate was seen at every distance (the
    # homography is extrapolated beyond it)
    xs, ys = np.meshgrid(np.linspace(80, 240, 9), np.linspace(64, 192, 9))
    pts = np.column_stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    for d in (1.125, 1.625, 2.125):  # between the calibrated distances
        a = pts @ model.homography(d).T
        b = pts @ geometric_ddtm(cams["ms680"], cams["ms800"], d).T
        err = np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max()
        assert err < 1.0, (d, err)  # the bar: both routes agree within 1 px
