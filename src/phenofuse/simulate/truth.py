"""Ground truth of a rendered capture: per-camera rasters and per-capture scalars.

See ``docs/simulator.md`` for the file layout.  Everything here is computed from the
noise-free renders (:class:`~phenofuse.simulate.render.CameraRender`) and the scene.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
import tifffile

from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import scene as sc
from phenofuse.simulate.acquire import CaptureResult, camera_weights
from phenofuse.simulate.render import TARGET, channel_light

ANGLE_BINS = np.arange(0.0, 91.0, 5.0)


def instance_boxes(ids: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Pixel count and inclusive box of each instance 0..n-1 of an id raster (-1 = none).

    Returns ``(count, x0, y0, x1, y1)``, int arrays of length ``n``; an absent instance has
    count 0 and an empty box (x0 = W, x1 = -1).
    """
    h, w = ids.shape
    sel = ids >= 0
    yy, xx = np.divmod(np.flatnonzero(sel), w)
    e = ids[sel]
    cnt = np.bincount(e, minlength=n)
    x0 = np.full(n, w)
    y0 = np.full(n, h)
    x1 = np.full(n, -1)
    y1 = np.full(n, -1)
    np.minimum.at(x0, e, xx)
    np.minimum.at(y0, e, yy)
    np.maximum.at(x1, e, xx)
    np.maximum.at(y1, e, yy)
    return cnt, x0, y0, x1, y1


def ear_centre_depths(scene: sc.Scene, cam: PinholeCamera) -> np.ndarray:
    """Camera-frame depths (m) of the ears whose rachis centre projects inside the image,
    hidden ones included (the truth of ear counts and densities per frame)."""
    if not len(scene.ear_base):
        return np.zeros(0)
    centres = 0.5 * (scene.ear_base + scene.ear_tip)
    xy = cam.project(centres, distort=False)
    inside = (
        (xy[:, 0] >= -0.5)
        & (xy[:, 1] >= -0.5)
        & (xy[:, 0] < cam.width - 0.5)
        & (xy[:, 1] < cam.height - 0.5)
    )
    return cam.to_camera(centres[inside])[:, 2]


def ears_truth(cap: CaptureResult, min_pixels: int = 5) -> list[dict]:
    """Every ear of the scene: 3-D rachis, top height, and per camera its visible box.

    Boxes are ``[x0, y0, x1, y1]`` in pixel coordinates (inclusive pixel centres) of the
    ear's visible pixels; ``pixels`` is the visible pixel count (0 = hidden or outside).
    """
    s = cap.scene
    out = []
    if len(s.ear_base) == 0:
        return out
    ear_faces = (s.face_organ == sc.EAR) & (s.face_object >= 0)  # the spike, not its awns
    vz = s.vertices[s.faces[ear_faces]].reshape(-1, 3)[:, 2]
    obj = np.repeat(s.face_object[ear_faces], 3)
    zmin = np.full(len(s.ear_base), np.inf)
    np.minimum.at(zmin, obj, vz)
    top = s.camera_height - zmin
    boxes = {}
    for name, r in cap.renders.items():
        ids = r.ear_id.ravel()
        sel = ids >= 0
        if not np.any(sel):
            boxes[name] = None
            continue
        boxes[name] = instance_boxes(r.ear_id, len(s.ear_base))
    for i in range(len(s.ear_base)):
        centre = 0.5 * (s.ear_base[i] + s.ear_tip[i])
        rec = {
            "ear_id": i,
            "base_m": [round(float(v), 5) for v in s.ear_base[i]],
            "tip_m": [round(float(v), 5) for v in s.ear_tip[i]],
            "centre_m": [round(float(v), 5) for v in centre],
            "top_height_m": round(float(top[i]), 5),
            "cameras": {},
        }
        for name, b in boxes.items():
            if b is None or b[0][i] < min_pixels:
                continue
            cnt, x0, y0, x1, y1 = b
            rec["cameras"][name] = {
                "pixels": int(cnt[i]),
                "box": [int(x0[i]), int(y0[i]), int(x1[i]), int(y1[i])],
            }
        if rec["cameras"]:
            out.append(rec)
    return out


def frame_ear_truth(
    cap: CaptureResult, camera: str, ears: list[dict], min_pixels: int = 20
) -> dict[str, float | int]:
    """Ears of one camera's frame: visible, in frame, and the density over its footprint.

    Parameters
    ----------
    cap
        The simulated capture (its scene and rig).
    camera
        A rendered camera of the rig.
    ears
        :func:`ears_truth` of the capture.
    min_pixels
        Fewest visible pixels of an ear in that camera for it to count as visible.

    Returns
    -------
    dict
        ``count_visible`` (ears with at least ``min_pixels`` visible pixels),
        ``count_in_frame`` (ears whose rachis centre projects inside the image, hidden ones
        included), ``density_frame_m2`` (``count_in_frame`` over the footprint
        ``(W / fx)(H / fy) z²`` at the median camera depth ``z`` of those centres, ears m⁻²)
        and ``ear_depth_m`` (that ``z``; the camera height when there is no ear).
    """
    cam = PinholeCamera.from_config(camera, cap.rig.cameras[camera])
    visible = sum(
        1 for e in ears if camera in e["cameras"] and e["cameras"][camera]["pixels"] >= min_pixels
    )
    zc = ear_centre_depths(cap.scene, cam)
    z = float(np.median(zc)) if len(zc) else float(cap.scene.camera_height)
    area = (cam.width / cam.K[0, 0]) * (cam.height / cam.K[1, 1]) * z**2
    return {
        "count_visible": int(visible),
        "count_in_frame": int(len(zc)),
        "density_frame_m2": float(len(zc) / area),
        "ear_depth_m": z,
    }


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if x.size else None


#: Spectral roles of the truth indices: (wanted centre nm, window nm). A role takes the
#: rig's band nearest the wanted centre inside the window (thesis rig: 800, 680, 720 nm;
#: MicaSense-like: 840, 668, 717 nm); NDVI = (nir - red) / (nir + red),
#: NDRE = (nir - red_edge) / (nir + red_edge), CIrededge = nir / red_edge - 1.
INDEX_ROLES = {
    "nir": (800.0, (760.0, 900.0)),
    "red": (680.0, (640.0, 700.0)),
    "red_edge": (720.0, (700.0, 745.0)),
}


def role_band(bands_nm: list[float], role: str) -> float | None:
    """Band centre (nm) of a spectral role (:data:`INDEX_ROLES`) among ``bands_nm``: the one
    nearest the role's centre inside its window, None when none lies inside."""
    centre, (lo, hi) = INDEX_ROLES[role]
    inside = [b for b in bands_nm if lo <= b <= hi]
    return min(inside, key=lambda b: abs(b - centre)) if inside else None


def capture_scalars(cap: CaptureResult, master: str = "ms800") -> dict:
    """Per-capture truth scalars (ratios, heights, leaf angles, BRF per band and organ,
    indices per organ at the rig's NIR / red / red-edge bands, ear count and density, CWSI
    inputs) in the master frame (the reference camera of a rig without a master)."""
    rig = cap.rig
    m = cap.renders[master]
    H = cap.scene.camera_height
    lab = m.labels
    hit = np.isfinite(m.depth)
    plant = hit & (lab != sc.SOIL) & (lab < 5)
    height = H - m.points[..., 2]
    out: dict = {"master": master}
    for code, name in sc.ORGAN_NAMES.items():
        out[f"ratio_{name}"] = float(np.mean(lab == code))
    out["ratio_plant"] = float(plant.mean())
    leaves = (lab == sc.LEAF) | (lab == sc.DAMAGED)
    out["ratio_leaf"] = float(leaves.mean())
    out["ratio_green"] = float(
        (
            (lab == sc.LEAF)
            | (lab == sc.STEM)
            | ((lab == sc.EAR) & (cap.scene.crop.get("ear_ripeness", 0) < 0.5))
        ).mean()
    )
    out["ratio_damage"] = float((lab == sc.DAMAGED).mean())
    out["ratio_sunlit_leaf"] = float((leaves & m.sunlit).sum() / max(leaves.sum(), 1))
    hp = height[plant]
    for q in (50, 75, 95):
        out[f"height_p{q}"] = float(np.percentile(hp, q)) if hp.size else None
    out["height_mean"] = float(hp.mean()) if hp.size else None
    out["height_histogram_m"] = (
        np.histogram(hp, bins=np.arange(0, 1.25, 0.05))[0].tolist() if hp.size else []
    )
    out["height_histogram_edges_m"] = [round(x, 2) for x in np.arange(0, 1.25, 0.05)]
    ang = m.normal_zenith_deg[leaves]
    out["leaf_angle_mean_visible_deg"] = float(ang.mean()) if ang.size else None
    out["leaf_angle_histogram_visible"] = np.histogram(ang, bins=ANGLE_BINS)[0].tolist()
    # area-weighted leaf inclination of the whole scene
    s = cap.scene
    lf = s.face_organ == sc.LEAF
    if np.any(lf):
        tri = s.vertices[s.faces[lf]].astype(float)  # leaf faces only
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cr, axis=1)
        a = 0.5 * norm
        z = np.degrees(np.arccos(np.clip(np.abs(cr[:, 2]) / np.maximum(norm, 1e-20), 0, 1)))
        out["leaf_angle_mean_scene_deg"] = float(np.average(z, weights=a))
        out["leaf_angle_histogram_scene"] = (
            np.histogram(z, bins=ANGLE_BINS, weights=a)[0] / a.sum()
        ).tolist()
        out["lai_scene"] = float(
            a.sum() / ((s.extent[1] - s.extent[0]) * (s.extent[3] - s.extent[2]))
        )
    out["leaf_angle_bins_deg"] = ANGLE_BINS.tolist()

    # BRF (effective reflectance) per band and organ, and indices, in each band's own camera
    organs = {
        "image": lambda r: np.isfinite(r.depth),
        "plant": lambda r: (r.labels != sc.SOIL) & (r.labels < 5),
        "leaves": lambda r: (r.labels == sc.LEAF) | (r.labels == sc.DAMAGED),
        "sunny_leaves": lambda r: ((r.labels == sc.LEAF) | (r.labels == sc.DAMAGED)) & r.sunlit,
        "shady_leaves": lambda r: ((r.labels == sc.LEAF) | (r.labels == sc.DAMAGED)) & ~r.sunlit,
        "ears": lambda r: r.labels == sc.EAR,
        "soil": lambda r: r.labels == sc.SOIL,
    }
    brf: dict[str, dict[str, float | None]] = {}
    for name in rig.bands():
        band = int(rig.cameras[name].band_nm)
        r = cap.renders[name]
        brf[str(band)] = {o: _median(r.reflectance[..., 0][f(r)]) for o, f in organs.items()}
    out["brf"] = brf
    roles = {role: role_band([float(b) for b in brf], role) for role in INDEX_ROLES}
    out["index_bands_nm"] = roles
    idx = {}
    for o in organs:
        if None in roles.values():  # a rig without NIR, red and red-edge bands
            break
        nir, red, edge = (brf[f"{roles[r]:g}"][o] for r in ("nir", "red", "red_edge"))
        if None in (nir, red, edge):
            idx[o] = None
            continue
        idx[o] = {
            "ndvi": (nir - red) / (nir + red),
            "ndre": (nir - edge) / (nir + edge),
            "cirededge": nir / edge - 1,
        }
    out["indices"] = idx

    # ears: visible in the master, density over the footprint at the ears' median depth
    ears = ears_truth(cap)
    frames = {name: frame_ear_truth(cap, name, ears) for name in cap.renders}
    out["ear_count_visible"] = frames[master]["count_visible"]
    out["ear_count_in_frame"] = frames[master]["count_in_frame"]
    out["ear_density_frame_m2"] = frames[master]["density_frame_m2"]
    # the same per camera: an RGB detector's count and density are those of its own frame
    out["ears_by_camera"] = frames
    out["ear_density_plot_m2"] = float(cap.scene.crop.get("ear_density", 0.0))

    # thermal / CWSI inputs
    th = cap.thermal
    out["cwsi_inputs"] = {
        "air_temperature_c": th.air_temperature_c,
        "vpd_kpa": th.vpd_kpa,
        "water_stress": th.water_stress,
        "sky_temperature_c": th.sky_temperature_c,
    }
    if "thermal" in cap.renders:
        t = cap.renders["thermal"]
        sl = ((t.labels == sc.LEAF) | (t.labels == sc.DAMAGED)) & t.sunlit
        out["cwsi_inputs"]["sunlit_leaf_temperature_c"] = _median(t.temperature[sl])
        out["cwsi_inputs"]["shaded_leaf_temperature_c"] = _median(
            t.temperature[(t.labels == sc.LEAF) & ~t.sunlit]
        )
    out["sun_zenith_deg"] = cap.light.sun_zenith_deg
    out["sun_azimuth_deg"] = cap.light.sun_azimuth_deg
    out["cloudiness"] = cap.light.cloudiness
    out["crop"] = cap.scene.crop
    return out, ears


#: Share of each panel target's side whose pixels the panel truth takes (about its centre).
PANEL_TRUTH_FRACTION = 0.6


def panel_truth(cap: CaptureResult) -> dict | None:
    """Truth of the reflectance panel of a panel capture: its pose and, per band, what each
    target renders and what it would render level.

    A flat Lambertian target tilted by ``θ`` from the horizontal gets the direct beam at
    incidence ``i`` (``cos i = n · s``) instead of the sun zenith ``z``, and sees a sky share
    ``(1 + cos θ) / 2`` (render.py's shading), so its effective reflectance (``π L / E``
    with ``E`` the horizontal global irradiance the ILS measures) is

        ρ_eff = ρ (E_dir cos i + E_dif (1 + cos θ) / 2) / (E_dir cos z + E_dif)

    for sunlit targets with an open sky: ``≈ ρ cos i / cos z`` under a clear sky. A panel held
    by hand is never exactly level; the per-date panel correction (thesis Ch. VII §5.4)
    carries that error into every BRF of the date. ``brf / level`` per band is the factor
    by which a panel capture's reference target reads high (> 1) or low.

    Parameters
    ----------
    cap
        A rendered capture whose scene holds the 4-target panel
        (:func:`phenofuse.simulate.targets.scene_with_target` with ``panel_texture``).

    Returns
    -------
    dict or None
        ``normal_rig`` (unit normal of the panel's face, rig frame: x image right, z down),
        ``tilt_deg`` (from the horizontal), ``sun_incidence_deg``, ``sun_zenith_deg`` (deg),
        and ``targets``: band (nm, as in the ``brf`` entry) -> target name ->
        ``{"brf": median ρ_eff of its central pixels (PANEL_TRUTH_FRACTION of its side),
        "level": ρ_eff of a level, sunlit target of its material under an open sky (its band
        reflectance), "pixels": count}``; ``brf`` is None when no pixel of the target is in
        view. None for a capture without the panel.
    """
    from phenofuse.simulate import targets as tg

    s = cap.scene
    if s.target_pose is None or not all(n in s.material_names for n in tg.PANEL_LAYOUT):
        return None
    R, centre = (np.asarray(x, dtype=np.float64) for x in s.target_pose)
    normal = -R[:, 2]  # the local +z axis points down (away from the cameras)
    sun = np.asarray(cap.sun_rig, dtype=np.float64)
    mu = float(np.cos(np.radians(cap.light.sun_zenith_deg)))
    out: dict = {
        "normal_rig": [float(x) for x in normal],
        "tilt_deg": float(np.degrees(np.arccos(np.clip(-normal[2], -1.0, 1.0)))),
        "sun_incidence_deg": float(np.degrees(np.arccos(np.clip(normal @ sun, -1.0, 1.0)))),
        "sun_zenith_deg": float(cap.light.sun_zenith_deg),
        "targets": {},
    }
    half = 0.5 * PANEL_TRUTH_FRACTION * tg.PANEL_TARGET_MM
    for name in cap.rig.bands():
        r = cap.renders.get(name)
        if r is None:
            continue
        cl = channel_light(camera_weights(cap.rig.cameras[name]), cap.light, s)
        local_mm = ((r.points.reshape(-1, 3).astype(np.float64) - centre) @ R)[:, :2] * 1000.0
        on_target = (r.labels.ravel() == TARGET) & np.all(np.isfinite(local_mm), axis=1)
        refl = r.reflectance[..., 0].ravel()
        entry = {}
        for target, (cx, cy) in tg.PANEL_LAYOUT.items():
            inside = (
                on_target
                & (np.abs(local_mm[:, 0] - cx) <= half)
                & (np.abs(local_mm[:, 1] - cy) <= half)
            )
            m = s.material_names.index(target)
            level = (cl.rho_dir[m, 0] * cl.e_dir[0] * mu + cl.rho_dif[m, 0] * cl.e_dif[0]) / (
                cl.e_glob[0]
            )
            entry[target] = {
                "brf": _median(refl[inside]),
                "level": float(level),
                "pixels": int(inside.sum()),
            }
        out["targets"][f"{int(cap.rig.cameras[name].band_nm)}"] = entry
    return out


def _tif(path: Path, array: np.ndarray) -> None:
    # integer label rasters compress ~20x at almost no cost; float rasters stay raw
    # (zlib level 1: twice as fast as the default level, files ~1.5x larger)
    if array.dtype.kind in "ui":
        tifffile.imwrite(
            path,
            array,
            photometric="minisblack",
            compression="zlib",
            compressionargs={"level": 1},
        )
    else:
        tifffile.imwrite(path, array, photometric="minisblack")


def write_capture_truth(cap: CaptureResult, folder: Path, correspondence: bool = True) -> dict:
    """Write ``truth/<capture_id>/`` and return the per-capture scalars."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, r in cap.renders.items():
        d = folder / name
        d.mkdir(exist_ok=True)
        _tif(d / "depth.tif", r.depth)
        _tif(d / "labels.tif", r.labels)
        _tif(d / "sunlit.tif", r.sunlit.astype(np.uint8))
        refl = r.reflectance if r.reflectance.shape[-1] > 1 else r.reflectance[..., 0]
        if cap.rig.cameras[name].kind != "thermal":
            _tif(d / "reflectance.tif", np.moveaxis(refl, -1, 0) if refl.ndim == 3 else refl)
        _tif(d / "temperature.tif", r.temperature)
        _tif(d / "ear_id.tif", r.ear_id)
        if name == cap.rig.reference:
            _tif(d / "height.tif", (cap.scene.camera_height - r.points[..., 2]).astype(np.float32))
    if correspondence and cap.correspondence:
        cd = folder / "correspondence"
        cd.mkdir(exist_ok=True)
        for name, xy in cap.correspondence.items():
            _tif(cd / f"{name}.tif", np.moveaxis(xy, -1, 0))
            _tif(cd / f"{name}_visible.tif", cap.corr_visible[name].astype(np.uint8))
    scalars, ears = capture_scalars(cap, cap.rig.reference)
    panel = panel_truth(cap)
    if panel is not None:
        scalars["panel"] = panel
    meta = {
        "times_s": cap.times,
        "exposures_s": cap.exposures,
        "band_irradiance_w_m2": {k: [float(x) for x in v] for k, v in cap.e_band.items()},
        "sun_vector_rig": [float(x) for x in cap.sun_rig],
        "wind_amplitude_m": cap.scene.wind_amplitude_m,
        "wind_direction_rig": [float(x) for x in cap.scene.wind_direction],
    }
    (folder / "ears.json").write_text(json.dumps(ears))
    (folder / "summary.json").write_text(json.dumps({**scalars, **meta}, indent=1, default=float))
    return {**scalars, **meta}


# --------------------------------------------------------------------------------------
# Reading the truth of a written campaign in an output frame
# --------------------------------------------------------------------------------------


def _reflectance(path: Path) -> np.ndarray:
    r = tifffile.imread(path).astype(np.float64)
    return r[0] if r.ndim == 3 else r


def frame_brf(
    capture_folder: str | Path,
    crop: Sequence[int],
    bands: Iterable[str],
    master: str | None = None,
) -> dict[str, float]:
    """Truth BRF (median effective reflectance) of each band over the scene of an output
    frame: the part of the master image a pipeline keeps (its registration crop).

    ``summary.json``'s ``brf.<band>.image`` is the median over each camera's *whole* image;
    a pipeline reports its image BRF over the crop that every registered camera sees, a
    smaller and, for a slave, shifted piece of the scene. On the 10 %-scale test campaigns
    of the thesis rig the master's median differs by +0.6 to +1.4 % between the two (crop
    84-88 x 72 of 128 x 102 px), as much as most of a 2 % tolerance. This is the truth to
    compare such a BRF with: for the master, the median over the crop; for a slave, the
    median over its own pixels inside the convex hull of the slave positions of the crop's
    master pixels (``correspondence/<slave>.tif``), i.e. the same piece of the scene, at
    the slave's own sampling (no resampling).

    Parameters
    ----------
    capture_folder
        ``truth/<capture_id>`` of a simulated campaign.
    crop
        ``(x0, y0, x1, y1)`` of the frame in the master image (px, half-open; ``frame.json``
        ``crop``).
    bands
        Sensor names of the bands.
    master
        The reference camera (default ``summary.json`` ``master``).

    Returns
    -------
    dict
        Sensor name -> median effective reflectance (BRF) over the frame's scene.
    """
    folder = Path(capture_folder)
    if master is None:
        master = json.loads((folder / "summary.json").read_text())["master"]
    x0, y0, x1, y1 = (int(v) for v in crop)
    out: dict[str, float] = {}
    for name in bands:
        own = _reflectance(folder / name / "reflectance.tif")
        if name == master:
            region = own[y0:y1, x0:x1]
            out[name] = float(np.median(region[np.isfinite(region)]))
            continue
        xy = tifffile.imread(folder / "correspondence" / f"{name}.tif")[:, y0:y1, x0:x1]
        pts = np.stack([xy[0].ravel(), xy[1].ravel()], axis=1)
        pts = pts[np.all(np.isfinite(pts), axis=1)].astype(np.float32)
        if len(pts) < 3:
            raise ValueError(f"{name}: no master pixel of the crop has a correspondence")
        hull = np.rint(cv2.convexHull(pts)[:, 0]).astype(np.int32)
        inside = np.zeros(own.shape, np.uint8)
        cv2.fillPoly(inside, [hull], 1)
        values = own[(inside > 0) & np.isfinite(own)]
        out[name] = float(np.median(values))
    return out


def panel_placement(
    capture_folder: str | Path, band_nm: float, target: str = "dark_grey"
) -> float | None:
    """How much a panel capture's target reads high because of the panel's placement:
    ``brf / level`` of :func:`panel_truth` (1 for a level panel under an open sky).

    Parameters
    ----------
    capture_folder
        ``truth/<capture_id>`` of a panel capture.
    band_nm
        Band centre (nm).
    target
        Panel target (``panel.toml`` ``reference_target``).

    Returns
    -------
    float or None
        None when the capture has no panel truth or the target is not in view in that band.
    """
    summary = json.loads((Path(capture_folder) / "summary.json").read_text())
    entry = ((summary.get("panel") or {}).get("targets") or {}).get(f"{int(band_nm)}", {})
    t = entry.get(target)
    if not t or t["brf"] is None:
        return None
    return float(t["brf"] / t["level"])
