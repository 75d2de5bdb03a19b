"""``--preset calibration``: the inputs of the calibration commands, with their truth.

Written under the campaign folder:

* ``calibration/chessboard/view_XX_<camera>.tif``: the 10 x 7-square chessboard (24 mm
  squares for the multispectral array, 26 mm for the stereo pair) at varied poses, seen by
  every RGB and multispectral camera at once (stereo views are the ``rgb_left`` /
  ``rgb_right`` images of the same view).
* ``calibration/disks/d<distance>_<camera>.tif``: the heated-disk target (12 black 4-cm
  disks, 3 rows, 4 cm apart, warm) on a cold white plate from 1.0 to 2.2 m every 0.05 m,
  seen by all nine cameras (thermal: warm disks).
* ``calibration/disks_tilted/tilt_XX_thermal.tif``: the same heated-disk target, tilted by
  20-40° about both axes at 0.6-1.0 m, placed in turn at the centre, corners and edges of
  the thermal image (12 views, rendered with 4 x 4 rays per pixel): the views that
  constrain the thermal camera's focal length (a fronto-parallel series does not). Listed
  as ``set = disks_tilted``.
* ``calibration/grey_card/card_XX_<camera>.tif``: a flat 18 % grey card (250 x 200 mm)
  on the soil, seen by the RGB pair in 3 views (centre at 1.0 m, upper left at 1.2 m,
  lower right at 1.5 m), listed as ``set = grey_card``; ``truth/calibration.json``
  (``grey_card``) holds the card's box in each image and the gains it gives (each channel's
  band irradiance under the preset's light, G = 1), what ``calibrate white-balance``
  should find.
* the response series: ~50 panel captures at increasing exposure times, listed in
  ``captures.csv`` as ``kind = panel`` rows with their ILS spectra (what
  ``phenofuse calibrate response`` reads).
* ``calibration/index.csv`` (set, view, camera, distance_m, path) and
  ``truth/calibration.json``: board poses, object points and the true image positions of
  every corner / disk centre per camera.

The tilted-disk series and the grey card read their settings from ``CalibrationParams``
when these fields exist there (or as ``calibration__<name>`` overrides), else from the
defaults of this module (:data:`TILTED_DISK_DEFAULTS`): ``disk_tilted_views`` (number of
views, 0 = none), ``disk_tilted_distances_m``, ``disk_tilted_deg`` (tilt range about x
and y), ``disk_tilted_supersample`` (rays per pixel side), ``grey_card_views`` (0-3, 0 =
none). Both series draw from their own random generators, so the other series of the set
are the same with or without them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from phenofuse.config import RigConfig
from phenofuse.geometry import PinholeCamera, rotation_matrix
from phenofuse.io.tables import manifest_columns
from phenofuse.simulate import targets as tg
from phenofuse.simulate.acquire import band_irradiance, digitise, render_rig, scene_extent
from phenofuse.simulate.light import Light, light_at
from phenofuse.simulate.params import SensorParams, SimulationParams
from phenofuse.simulate.render import ThermalInputs
from phenofuse.simulate.rig import thesis_rig_dict
from phenofuse.simulate.scene import Scene


def _project(
    cam: PinholeCamera, pts_plane_mm: np.ndarray, R: np.ndarray, c: np.ndarray, distort: bool
) -> list:
    local = np.column_stack([pts_plane_mm / 1000.0, np.zeros(len(pts_plane_mm))])
    X = local @ R.T + c
    return np.round(cam.project(X, distort=distort), 3).tolist()


#: Defaults of the tilted heated-disk series and the grey card (overridable as
#: ``calibration__<name>``).
TILTED_DISK_DEFAULTS = {
    "disk_tilted_views": 12,
    "disk_tilted_distances_m": [0.6, 0.8, 1.0],
    "disk_tilted_deg": [20.0, 40.0],
    "disk_tilted_supersample": 4,
    "grey_card_views": 3,
}
#: Grey-card views: (x, y) position in the image (fractions of the half-field, as
#: :data:`_AIMS`) and distance (m) of the card's centre.
GREY_CARD_VIEWS = [((0.0, 0.0), 1.0), ((-0.45, -0.4), 1.2), ((0.5, 0.45), 1.5)]


def _cal_setting(cal, name: str):
    """A calibration-preset setting: ``CalibrationParams``'s field, else the default."""
    value = getattr(cal, name, None)
    return TILTED_DISK_DEFAULTS[name] if value is None else value


#: image positions (x, y in [-1, 1], fractions of the room left around the board) a
#: careful operator covers: centre, the four corners, the four edge middles
_AIMS = [(0, 0), (-1, -1), (1, 1), (1, -1), (-1, 1), (0, -1), (0, 1), (-1, 0), (1, 0)]


def _board_outline_mm(nx: int, ny: int, sq: float) -> np.ndarray:
    """Corners (4, 2) of the printed chessboard, white border included (plane mm, origin =
    first inner corner, :func:`~phenofuse.simulate.targets.chessboard_texture`)."""
    x0, y0, x1, y1 = -2 * sq, -2 * sq, (nx + 1) * sq, (ny + 1) * sq
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _inside(
    cams: list[PinholeCamera], outline_m: np.ndarray, R: np.ndarray, centre: np.ndarray, m: float
) -> bool:
    X = outline_m @ R.T + centre
    for cam in cams:
        uv = cam.project(X, distort=False)
        mx, my = m * cam.width, m * cam.height
        if not (
            np.all(np.isfinite(uv))
            and uv[:, 0].min() >= mx
            and uv[:, 0].max() <= cam.width - 1 - mx
            and uv[:, 1].min() >= my
            and uv[:, 1].max() <= cam.height - 1 - my
        ):
            return False
    return True


def _aim(cam: PinholeCamera, x: float, y: float, dist: float) -> np.ndarray:
    """Rig point at depth ``dist`` (m) on the camera's ray of normalised coordinates x, y."""
    return cam.C + cam.R @ np.array([x * dist, y * dist, dist])


def board_poses(
    cams: list[PinholeCamera],
    outline_mm: np.ndarray,
    n_views: int,
    distances_m: list[float],
    tilt_deg: list[float],
    margin: float,
    rng: np.random.Generator,
) -> list[tuple[tuple[float, float, float], np.ndarray]]:
    """Board poses of a good calibration set, as a careful operator shoots it.

    View ``k`` aims at one of nine image positions (centre, corners, edge middles, in
    turn), at one of the distances (each position visits several), with the board tilted
    by ``U(tilt_deg)`` about both the x and the y axis (signs alternating so that every
    quadrant of tilt directions is covered) and up to ±15° about z. The board centre is
    then pushed as far towards the aimed position as the ``cams`` (all the cameras that
    shoot the view) allow with the whole printed board ``margin`` (fraction of the image
    size) inside every image; a board too large for its distance is moved back by 5 %
    steps.

    Parameters
    ----------
    cams
        Cameras that see every view (rig frame); the first one aims.
    outline_mm
        (4, 2) corners of the printed board in its plane (mm, plane origin).
    n_views
        Number of views.
    distances_m
        Board-centre distances (m) the views cycle through (jittered ±3 %).
    tilt_deg
        ``[min, max]`` tilt magnitude about the x and about the y axis (deg).
    margin
        Free border kept in every image (fraction of width / height).
    rng
        Random draws (tilt magnitudes, z rotation, distance jitter).

    Returns
    -------
    list of (rotation_deg, centre)
        ``rotation_deg`` (x, y, z) of :func:`phenofuse.geometry.rotation_matrix` and the
        rig-frame position (m) of the outline's centre.
    """
    ref = cams[0]
    tx = (ref.width / 2) / ref.K[0, 0]
    ty = (ref.height / 2) / ref.K[1, 1]
    mid = outline_mm.mean(0)
    local = np.column_stack([(outline_mm - mid) / 1000.0, np.zeros(len(outline_mm))])
    out = []
    for k in range(n_views):
        ax, ay = _AIMS[k % len(_AIMS)]
        d = distances_m[(k + k // len(_AIMS)) % len(distances_m)] * rng.uniform(0.97, 1.03)
        sx = 1.0 if k % 2 == 0 else -1.0
        sy = 1.0 if (k // 2) % 2 == 0 else -1.0
        rot = (
            sx * float(rng.uniform(*tilt_deg)),
            sy * float(rng.uniform(*tilt_deg)),
            float(rng.uniform(-15, 15)),
        )
        R = rotation_matrix(rot)

        def fits(s: float, dist: float, ax=ax, ay=ay, R=R) -> bool:
            return _inside(cams, local, R, _aim(ref, ax * s * tx, ay * s * ty, dist), margin)

        for _ in range(60):  # a board too large for its distance moves back by 5 % steps
            if fits(0.0, d):
                break
            d *= 1.05
        lo, hi = 0.0, 1.0
        if fits(hi, d):
            lo = hi
        for _ in range(20):
            mid_s = 0.5 * (lo + hi)
            if fits(mid_s, d):
                lo = mid_s
            else:
                hi = mid_s
        out.append((rot, _aim(ref, ax * lo * tx, ay * lo * ty, d)))
    return out


def _supersampled_rig(rig_dict: dict, k: int) -> RigConfig:
    """The rig with every camera's pixel split into k x k sub-pixels (same optics)."""
    cams = {}
    for n, c in rig_dict["cameras"].items():
        c = {key: v for key, v in c.items() if key not in ("hfov_deg", "vfov_deg")}
        c.update(
            width=c["width"] * k,
            height=c["height"] * k,
            fx=c["fx"] * k,
            fy=c["fy"] * k,
            cx=(c["cx"] + 0.5) * k - 0.5,
            cy=(c["cy"] + 0.5) * k - 0.5,
        )
        cams[n] = c
    return RigConfig.model_validate({**rig_dict, "cameras": cams})


def _area_sampled(
    rig: RigConfig,
    hi: RigConfig | None,
    scene: Scene,
    light: Light,
    p: SimulationParams,
    th: ThermalInputs,
    rng: np.random.Generator,
    sensors: list[str],
) -> dict[str, np.ndarray]:
    """DN images whose pixels integrate the scene over their area.

    The renderer casts one ray per pixel centre (point sampling: a chessboard edge is a
    staircase and corner detectors are biased by it). Here each pixel is the mean of k x k
    rays (box filter over the pixel, as a sensor integrates), then the sensor model
    (exposure, shot and read noise, quantisation) is applied at the native resolution.
    ``hi`` is :func:`_supersampled_rig` of ``rig`` (None: one ray per pixel).
    """
    if hi is None:
        cap = render_rig(
            rig,
            scene,
            light,
            p.sensor,
            p.light,
            th,
            0.0,
            rng,
            sensors=sensors,
            correspondence=False,
        )
        return {n: cap.images[n] for n in sensors}
    quiet = SensorParams.model_validate({**p.sensor.model_dump(), "noise": False})
    cap = render_rig(
        hi, scene, light, quiet, p.light, th, 0.0, rng, sensors=sensors, correspondence=False
    )
    out = {}
    for n in sensors:
        cfg = rig.cameras[n]
        refl = cap.renders[n].reflectance
        low = cv2.resize(refl, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
        low = low.reshape(cfg.height, cfg.width, refl.shape[2])
        out[n], _ = digitise(low, cap.e_band[n], cap.exposures[n], cfg, p.sensor, rng)
    return out


def _posed_target_scene(tex, names, rhos, extent, p, rot, aim, centre_mm, view: int):
    """The target's scene with its centre ``centre_mm`` (target mm) at ``aim`` (rig m),
    rotated by ``rot`` (deg about x, y, z); seeded by the view: ``(scene, R, origin)``,
    ``origin`` the target's first corner (rig m)."""
    R = rotation_matrix(rot)
    origin = aim - R @ np.array([centre_mm[0] / 1000, centre_mm[1] / 1000, 0.0])
    scene = tg.scene_with_target(
        tex,
        names,
        rhos,
        extent,
        p.scene,
        float(origin[2]),
        (float(origin[0]), float(origin[1])),
        rot,
        seed=p.seed + view,
    )
    return scene, R, origin


def _tilted_disk_views(
    out: Path,
    p: SimulationParams,
    rig: RigConfig,
    rig_dict: dict,
    cams: dict[str, PinholeCamera],
    name: str,
    extent: tuple[float, float, float, float],
    light: Light,
    th: ThermalInputs,
    n_views: int,
    index: list[dict],
    truth: dict,
) -> None:
    """Render the tilted heated-disk series of the thermal camera ``name``.

    Poses as a careful operator shoots them (:func:`board_poses`: centre, corners, edges of
    the image in turn, tilted about both axes, the whole plate inside the image). Each pixel
    averages k x k rays of the apparent temperature, then the camera's NETD is restored
    (the k x k average divides the rendered noise by k).
    """
    from phenofuse.simulate.campaign import _write_image

    cal = p.calibration
    k = int(_cal_setting(cal, "disk_tilted_supersample"))
    tex, names, rhos, centres = tg.disk_target_texture(
        5, cal.disk_temperature_c, cal.plate_temperature_c
    )
    pts = centres.reshape(-1, 2)
    h_t, w_t = tex.image.shape
    x0, y0 = tex.origin_mm
    x1, y1 = x0 + w_t * tex.mm_per_texel, y0 + h_t * tex.mm_per_texel
    outline = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    mid_mm = outline.mean(0)
    poses = board_poses(
        [cams[name]],
        outline,
        n_views,
        list(_cal_setting(cal, "disk_tilted_distances_m")),
        list(_cal_setting(cal, "disk_tilted_deg")),
        0.03,
        np.random.default_rng([p.seed, 81]),
    )
    hi = _supersampled_rig(rig_dict, k) if k > 1 else rig
    cfg = rig.cameras[name]
    for v, (rot, aim) in enumerate(poses):
        scene, R, origin = _posed_target_scene(tex, names, rhos, extent, p, rot, aim, mid_mm, v)
        rng = np.random.default_rng([p.seed, 82, v])
        cap = render_rig(
            hi, scene, light, p.sensor, p.light, th, 0.0, rng, sensors=[name], correspondence=False
        )
        img = cap.images[name]
        if k > 1:
            img = cv2.resize(img, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
            netd = p.sensor.thermal_netd_k * np.sqrt(1.0 - 1.0 / k**2)
            img = (img + rng.normal(0, netd, img.shape)).astype(np.float32)
        rel = f"calibration/disks_tilted/tilt_{v:02d}_{name}.tif"
        _write_image(out / rel, img)
        dist = float(aim[2])
        index.append(
            {
                "set": "disks_tilted",
                "view": v,
                "camera": name,
                "distance_m": round(dist, 3),
                "path": rel,
            }
        )
        truth["disks_tilted"].append(
            {
                "view": v,
                "camera": name,
                "rotation_deg": list(rot),
                "origin_m": origin.tolist(),
                "distance_m": dist,
                "disk_centres_mm": pts.tolist(),
                "image_points": {name: _project(cams[name], pts, R, origin, p.sensor.distortion)},
            }
        )


def _grey_card_views(
    out: Path,
    p: SimulationParams,
    rig: RigConfig,
    cams: dict[str, PinholeCamera],
    names: list[str],
    extent: tuple[float, float, float, float],
    light: Light,
    th: ThermalInputs,
    index: list[dict],
    truth: dict,
) -> None:
    """Render the grey card on the soil for the RGB cameras ``names`` (the first aims)."""
    from phenofuse.simulate.campaign import _write_image

    tex, mats, rhos = tg.grey_card_texture(5)
    w, h = tg.GREY_CARD_MM
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    glob = light.global_horizontal
    gains = {}
    for n in names:
        e = band_irradiance(rig.cameras[n], glob)
        gains[n] = [round(float(v / e[1]), 5) for v in e]
    rec = {"reflectance": tg.GREY_CARD_REFLECTANCE, "size_mm": [w, h], "gains": gains}
    rec["views"] = []
    n_views = int(_cal_setting(p.calibration, "grey_card_views"))
    ref = cams[names[0]]
    tx, ty = (ref.width / 2) / ref.K[0, 0], (ref.height / 2) / ref.K[1, 1]
    for v, ((ax, ay), dist) in enumerate(GREY_CARD_VIEWS[:n_views]):
        centre = _aim(ref, ax * tx, ay * ty, dist)
        scene = tg.scene_with_target(
            tex,
            mats,
            rhos,
            extent,
            p.scene,
            float(centre[2]),
            (float(centre[0]), float(centre[1])),
            (0.0, 0.0, 0.0),
            seed=p.seed + 40 + v,
        )
        rng = np.random.default_rng([p.seed, 83, v])
        cap = render_rig(
            rig, scene, light, p.sensor, p.light, th, 0.0, rng, sensors=names, correspondence=False
        )
        boxes = {}
        for n in names:
            rel = f"calibration/grey_card/card_{v:02d}_{n}.tif"
            _write_image(out / rel, cap.images[n])
            index.append(
                {"set": "grey_card", "view": v, "camera": n, "distance_m": dist, "path": rel}
            )
            uv = np.array(_project(cams[n], corners, np.eye(3), centre, p.sensor.distortion))
            boxes[n] = [float(uv[:, 0].min()), float(uv[:, 1].min())] + [
                float(uv[:, 0].max()),
                float(uv[:, 1].max()),
            ]
        rec["views"].append({"view": v, "centre_m": centre.tolist(), "image_box": boxes})
    truth["grey_card"] = rec


def write_calibration_set(out: Path, p: SimulationParams) -> Path:
    """Write the calibration preset into ``out``; return the campaign.toml path."""
    from phenofuse.simulate.campaign import (
        SIM_PLOT_COLUMNS,
        _rig,
        _write_ils,
        _write_image,
        write_common,
    )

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

    # chessboards: one board per kind (ms 24 mm, rgb 26 mm). The stereo pair shoots shared
    # views (both cameras see each pose); each multispectral camera is calibrated alone, on
    # views placed in its own image. Poses do not depend on which cameras render.
    hi_rigs = {
        kind: _supersampled_rig(rig_dict, k) if k > 1 else None
        for kind, k in cal.chessboard_supersample.items()
    }
    keep = set(sensors_vis if cal.chessboard_cameras is None else cal.chessboard_cameras)
    groups = [("ms", [n]) for n in sensors_vis if rig.cameras[n].kind == "mono"] + [
        ("rgb", [n for n in sensors_vis if rig.cameras[n].kind == "rgb"])
    ]
    for g_i, (kind, group) in enumerate(groups):
        sq = cal.chessboard_square_mm[kind]
        tex, names, rhos = tg.chessboard_texture(5, tuple(cal.chessboard_inner), sq)
        nx, ny = cal.chessboard_inner
        obj = np.array([(i * sq, j * sq) for j in range(ny) for i in range(nx)], float)
        centre_mm = np.array([(nx - 1) * sq / 2, (ny - 1) * sq / 2])
        poses = board_poses(
            [cams[n] for n in group],
            _board_outline_mm(nx, ny, sq),
            cal.chessboard_views,
            cal.chessboard_distances_m[kind],
            cal.chessboard_tilt_deg,
            cal.chessboard_margin,
            np.random.default_rng([p.seed, 78, g_i]),
        )
        shoot = [n for n in group if n in keep]
        if not shoot:
            continue
        for v, (rot, aim) in enumerate(poses):
            dist = float(aim[2])
            # the board centre (not the first corner) at the chosen point
            scene, R, centre = _posed_target_scene(
                tex, names, rhos, extent, p, rot, aim, centre_mm, v
            )
            images = _area_sampled(
                rig,
                hi_rigs.get(kind),
                scene,
                light,
                p,
                th,
                np.random.default_rng([p.seed, 79, g_i, v]),
                shoot,
            )
            rec = {
                "set": kind,
                "view": v,
                "square_mm": sq,
                "rotation_deg": list(rot),
                "origin_m": centre.tolist(),
                "distance_m": dist,
                "object_points_mm": obj.tolist(),
                "image_points": {},
            }
            for n in shoot:
                rel = f"calibration/chessboard/{kind}_view_{v:02d}_{n}.tif"
                _write_image(out / rel, images[n])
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

    # tilted heated-disk views for the thermal camera's intrinsics
    thermal = [n for n, cfg in rig.cameras.items() if cfg.kind == "thermal"]
    n_tilted = int(_cal_setting(cal, "disk_tilted_views"))
    truth["disks_tilted"] = []
    if thermal and n_tilted > 0:
        _tilted_disk_views(
            out, p, rig, rig_dict, cams, thermal[0], extent, light, th, n_tilted, index, truth
        )

    # grey card for the RGB cameras' white balance
    rgb = [n for n, cfg in rig.cameras.items() if cfg.kind == "rgb"]
    if rgb and int(_cal_setting(cal, "grey_card_views")) > 0:
        _grey_card_views(out, p, rig, cams, rgb, extent, light, th, index, truth)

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
    pd.DataFrame(rows)[manifest_columns(list(rig.cameras))].to_csv(
        out / "captures.csv", index=False
    )
    pd.DataFrame(columns=list(SIM_PLOT_COLUMNS)).to_csv(out / "plots.csv", index=False)
    pd.DataFrame(index).to_csv(out / "calibration" / "index.csv", index=False)
    (out / "truth").mkdir(exist_ok=True)
    truth["response"] = {"ils_miscalibration": factor, "exposure_scales": scales.tolist()}
    truth["rig"] = rig_dict
    (out / "truth" / "calibration.json").write_text(json.dumps(truth))
    return write_common(out, p, rig_dict, {})
