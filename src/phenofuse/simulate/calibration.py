"""``--preset calibration``: the inputs of the calibration commands, with their truth.

Written under the campaign folder:

* ``calibration/chessboard/view_XX_<camera>.tif``: the 10 x 7-square chessboard (24 mm
  squares for the multispectral array, 26 mm for the stereo pair) at varied poses, seen by
  every RGB and multispectral camera at once (stereo views are the ``rgb_left`` /
  ``rgb_right`` images of the same view).
* ``calibration/disks/d<distance>_<camera>.tif``: the heated-disk target (12 black 4-cm
  disks, 3 rows, 4 cm apart, warm) on a cold white plate from 1.0 to 2.2 m every 0.05 m,
  seen by all nine cameras (thermal: warm disks).
* the response series: ~50 panel captures at increasing exposure times, listed in
  ``captures.csv`` as ``kind = panel`` rows with their ILS spectra (what
  ``phenofuse calibrate response`` reads).
* ``calibration/index.csv`` (set, view, camera, distance_m, path) and
  ``truth/calibration.json``: board poses, object points and the true image positions of
  every corner / disk centre per camera.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from phenofuse.config import RigConfig
from phenofuse.geometry import PinholeCamera, rotation_matrix
from phenofuse.simulate import targets as tg
from phenofuse.simulate.capture import band_irradiance, digitise, render_rig, scene_extent
from phenofuse.simulate.light import light_at
from phenofuse.simulate.params import SimulationParams
from phenofuse.simulate.render import ThermalInputs
from phenofuse.simulate.rig import thesis_rig_dict


def _project(
    cam: PinholeCamera, pts_plane_mm: np.ndarray, R: np.ndarray, c: np.ndarray, distort: bool
) -> list:
    local = np.column_stack([pts_plane_mm / 1000.0, np.zeros(len(pts_plane_mm))])
    X = local @ R.T + c
    return np.round(cam.project(X, distort=distort), 3).tolist()


def write_calibration_set(out: Path, p: SimulationParams) -> Path:
    """Write the calibration preset into ``out``; return the campaign.toml path."""
    from phenofuse.simulate.campaign import _rig, _write_ils, _write_image, write_common

    c = p.campaign
    cal = p.calibration
    rig_dict = _rig(p)
    rig = RigConfig.model_validate(rig_dict)
    cams = {n: PinholeCamera.from_config(n, cfg) for n, cfg in rig.cameras.items()}
    p.scene.camera_height_m = 2.6  # soil far behind the targets (disks up to 2.2 m)
    extent = scene_extent(RigConfig.model_validate(thesis_rig_dict(1.0)), 2.6, 0.1)
    when = pd.Timestamp(f"{c.sowing_date}T12:30:00", tz=c.timezone) + pd.Timedelta(days=150)
    light = light_at(when, c.latitude, c.longitude, c.elevation_m, 0.4)
    th = ThermalInputs(18.0, 0.8, 0.1, 5.0, 0.2)
    rng = np.random.default_rng([p.seed, 77])
    index, truth = [], {"chessboard": [], "disks": []}
    sensors_vis = [n for n, cfg in rig.cameras.items() if cfg.kind != "thermal"]

    # chessboards: one board per kind (ms 24 mm, rgb 26 mm), views shared by the cameras
    for kind, cams_kind in (
        ("ms", [n for n in sensors_vis if rig.cameras[n].kind == "mono"]),
        ("rgb", [n for n in sensors_vis if rig.cameras[n].kind == "rgb"]),
    ):
        sq = cal.chessboard_square_mm[kind]
        tex, names, rhos = tg.chessboard_texture(5, tuple(cal.chessboard_inner), sq)
        nx, ny = cal.chessboard_inner
        obj = np.array([(i * sq, j * sq) for j in range(ny) for i in range(nx)], float)
        centre_mm = np.array([(nx - 1) * sq / 2, (ny - 1) * sq / 2])
        for v in range(cal.chessboard_views):
            rot = (
                float(rng.uniform(-20, 20)),
                float(rng.uniform(-20, 20)),
                float(rng.uniform(-10, 10)),
            )
            R = rotation_matrix(rot)
            dist = float(rng.uniform(0.9, 1.3))
            off = np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.04, 0.06)]) + (
                np.array([0, 0.07]) if kind == "rgb" else 0
            )
            # put the board centre (not the first corner) at the chosen point
            shift = R @ np.array([centre_mm[0] / 1000, centre_mm[1] / 1000, 0.0])
            centre = np.array([off[0], off[1], dist]) - shift
            scene = tg.scene_with_target(
                tex,
                names,
                rhos,
                extent,
                p.scene,
                float(centre[2]),
                (float(centre[0]), float(centre[1])),
                rot,
                seed=p.seed + v,
            )
            cap = render_rig(
                rig,
                scene,
                light,
                p.sensor,
                p.light,
                th,
                0.0,
                rng,
                sensors=cams_kind,
                correspondence=False,
            )
            rec = {
                "set": kind,
                "view": v,
                "square_mm": sq,
                "rotation_deg": rot,
                "origin_m": centre.tolist(),
                "object_points_mm": obj.tolist(),
                "image_points": {},
            }
            for n in cams_kind:
                rel = f"calibration/chessboard/{kind}_view_{v:02d}_{n}.tif"
                _write_image(out / rel, cap.images[n])
                index.append(
                    {
                        "set": f"chessboard_{kind}",
                        "view": v,
                        "camera": n,
                        "distance_m": round(dist, 3),
                        "path": rel,
                    }
                )
                rec["image_points"][n] = _project(cams[n], obj, R, centre, p.sensor.distortion)
            truth["chessboard"].append(rec)

    # heated-disk target seen by every camera at each distance
    tex, names, rhos, centres = tg.disk_target_texture(
        5, cal.disk_temperature_c, cal.plate_temperature_c
    )
    pts = centres.reshape(-1, 2)
    mid = pts.mean(0) / 1000.0
    for d in cal.disk_distances_m:
        origin = np.array([-mid[0], -mid[1] + 0.01, d])
        scene = tg.scene_with_target(
            tex,
            names,
            rhos,
            extent,
            p.scene,
            d,
            (float(origin[0]), float(origin[1])),
            (0.0, 0.0, 0.0),
            seed=p.seed,
        )
        cap = render_rig(rig, scene, light, p.sensor, p.light, th, 0.0, rng, correspondence=False)
        rec = {
            "distance_m": d,
            "origin_m": origin.tolist(),
            "disk_centres_mm": pts.tolist(),
            "image_points": {},
        }
        for n in rig.cameras:
            rel = f"calibration/disks/d{d:.2f}_{n}.tif"
            _write_image(out / rel, cap.images[n])
            index.append({"set": "disks", "view": "", "camera": n, "distance_m": d, "path": rel})
            rec["image_points"][n] = _project(cams[n], pts, np.eye(3), origin, p.sensor.distortion)
        truth["disks"].append(rec)

    # response series: the panel at 1 m, ~50 exposure times from 0.05x to 2.5x auto-exposure
    tex, names, rhos = tg.panel_texture(5)
    scene = tg.scene_with_target(
        tex, names, rhos, extent, p.scene, 1.0, (0.0, 0.0), (0.0, 0.0, 6.0), seed=p.seed
    )
    cap = render_rig(rig, scene, light, p.sensor, p.light, th, 0.0, rng, correspondence=False)
    factor = float(1 + rng.normal(0, p.light.ils_miscalibration_sd))
    rows = []
    scales = np.geomspace(0.05, 2.5, cal.response_exposures)
    glob = light.global_horizontal
    for k, s in enumerate(scales):
        cid = f"R{k + 1:03d}"
        t_k = when + pd.Timedelta(seconds=5 * k)
        row = {"capture_id": cid, "plot_id": "", "time": t_k.isoformat(), "kind": "panel"}
        for n, cfg in rig.cameras.items():
            rel = f"images/response/{cid}_{n}.tif"
            if cfg.kind == "thermal":
                _write_image(out / rel, cap.images[n])
                row[f"exposure_{n}"] = ""
            else:
                eb = band_irradiance(cfg, glob)
                t = float(round(cap.exposures[n] * s, 6))
                dn, _ = digitise(cap.renders[n].reflectance, eb, t, cfg, p.sensor, rng)
                _write_image(out / rel, dn)
                row[f"exposure_{n}"] = f"{t:.6f}"
            row[n] = rel
        ils_rel = f"ils/response/{cid}.csv"
        _write_ils(out / ils_rel, glob * factor)
        row["ils"] = ils_rel
        rows.append(row)
    sensors = list(rig.cameras)
    cols = [
        "capture_id",
        "plot_id",
        "time",
        "kind",
        *sensors,
        *[f"exposure_{s}" for s in sensors],
        "ils",
    ]
    pd.DataFrame(rows)[cols].to_csv(out / "captures.csv", index=False)
    pd.DataFrame(
        [
            {
                "plot_id": "",
                "trial": "",
                "block": "",
                "treatment": "",
                "n_tillering": "",
                "n_stem": "",
                "n_flag": "",
                "fungicide": "",
                "sowing_date": c.sowing_date,
                "variety": c.variety,
            }
        ]
    ).iloc[:0].to_csv(out / "plots.csv", index=False)
    pd.DataFrame(index).to_csv(out / "calibration" / "index.csv", index=False)
    (out / "truth").mkdir(exist_ok=True)
    truth["response"] = {"ils_miscalibration": factor, "exposure_scales": scales.tolist()}
    truth["rig"] = rig_dict
    (out / "truth" / "calibration.json").write_text(json.dumps(truth))
    return write_common(out, p, rig_dict, {})
