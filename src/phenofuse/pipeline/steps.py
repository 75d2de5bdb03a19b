"""Every pipeline step, declared once, in the order the runner executes them.

A step function is glue: it fetches images and earlier products from the
:class:`~phenofuse.pipeline.framework.StepContext`, calls pure stage functions and returns a
:class:`~phenofuse.pipeline.framework.StepOutput`.  To add a step, write its function here and
append a :class:`~phenofuse.pipeline.framework.Step` to :data:`STEPS` (see
``docs/architecture.md``).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd

from phenofuse.calibrate.cli_ddtm import load_ddtm
from phenofuse.config import PanelConfig, PlantMaskParams, TraitParams
from phenofuse.ears import EarModelError, EarParams, ears_capture, make_detector
from phenofuse.ears.density import resolution_check
from phenofuse.geometry import rig_cameras
from phenofuse.io.images import InputError
from phenofuse.params.ears import resolve_model_path
from phenofuse.params.registration import RegistrationParams
from phenofuse.params.stereo import StereoParams
from phenofuse.pipeline.framework import (
    Step,
    StepContext,
    StepOutput,
    StepSkipped,
    TraitValue,
    resolve_role,
)
from phenofuse.radiometry import (
    BandSpec,
    PanelCorrection,
    PanelObservation,
    RadiometryParams,
    RadiometryUnavailable,
    ils_band_irradiance,
    observe_panel,
    panel_correction,
    panel_measured_brf,
    reflectance,
    sky_conditions,
)
from phenofuse.radiometry import qc_messages as brf_qc_messages
from phenofuse.register.depth import depth_from_points
from phenofuse.register.rig import register_capture
from phenofuse.segment.organs import OrganParams, organ_masks
from phenofuse.segment.plant import nir_plant_mask, relative_rgb, rgb_plant_mask
from phenofuse.stereo.descriptors import ear_top_height
from phenofuse.stereo.errors import StereoInputError
from phenofuse.stereo.measure import stereo_capture
from phenofuse.traits import INDICES, compute_index, organ_median
from phenofuse.traits import thermal as th


def plant_step(ctx: StepContext) -> StepOutput:
    """Plant / background mask and plant ratio.

    With the master (800-nm) camera: threshold at the first local minimum of its histogram
    (SPEC §5). Without it: Excess Red on the RGB camera (SPEC §2).  When an RGB camera is
    present the green ratio (ExR < threshold on RGB) is reported too.
    """
    p: PlantMaskParams = ctx.params  # type: ignore[assignment]
    rig, cap = ctx.rig, ctx.capture
    out = StepOutput()
    master = resolve_role("master", rig)
    rgb = resolve_role("rgb", rig)
    green_mask = None
    rgb_method = ""
    if rgb is not None and cap.has(rgb):
        try:
            gains = rig.cameras[rgb].channel_gains
            green_mask, t, how = rgb_plant_mask(
                ctx.image(rgb), p.exr_threshold, gains, adaptive=p.exr_adaptive
            )
            rgb_method = f"excess_red_lt(threshold={t:.3g},{how},sensor={rgb})"
            if how != "relative_reflectance":
                out.qc.append(
                    (
                        f"exr_on_digital_numbers:{rgb}",
                        f"{rgb} has no channel_gains in rig.toml: Excess Red on raw digital "
                        f"numbers with the {how} threshold {t:.3f} (the thesis' 0.05 holds on "
                        "relative reflectance); green_ratio may be off once the canopy closes",
                    )
                )
        except InputError as exc:
            if master is None or not cap.has(master):
                raise
            out.qc.append((exc.reason, f"{exc.message}; no green_ratio"))
    nir = None
    if master is not None and cap.has(master):
        try:
            nir = _crop(ctx.image(master), _frame_crop(ctx))
        except InputError as exc:
            if green_mask is None:
                raise
            # degrade to the RGB mask rather than lose the capture's plant traits
            out.qc.append((exc.reason, f"{exc.message}; plant mask from {rgb} Excess Red"))
    if nir is not None:
        cam = rig.cameras[master]
        mask, thr = nir_plant_mask(
            nir, cam.max_dn, tuple(p.nir_search_range), p.histogram_bins, p.histogram_smoothing
        )
        method = (
            f"nir_first_histogram_minimum(sensor={master},band={cam.band_nm:g}nm,"
            f"window={p.nir_search_range[0]:g}-{p.nir_search_range[1]:g}/255,"
            f"bins={p.histogram_bins},smoothing={p.histogram_smoothing:g})"
        )
        if thr.method != "first_minimum":
            out.qc.append(
                (
                    f"plant_threshold_fallback:{master}",
                    f"no histogram minimum in the search window; Otsu threshold "
                    f"{thr.value:.1f} DN used",
                )
            )
            method = method.replace("nir_first_histogram_minimum", "nir_otsu_fallback")
        out.meta["method"] = method
        out.meta["plant_threshold_dn"] = thr.value
        out.meta["plant_threshold_method"] = thr.method
        reference = master
    else:
        mask, method, reference = green_mask, rgb_method, rgb
    h, w = mask.shape
    out.rasters["plant"] = mask.astype(np.uint8)
    out.frame = {"reference": reference, "crop": [0, 0, int(w), int(h)]}
    out.traits.append(TraitValue("image", "plant_ratio", float(mask.mean()), "fraction", method))
    if green_mask is not None:
        out.traits.append(
            TraitValue("image", "green_ratio", float(green_mask.mean()), "fraction", rgb_method)
        )
    return out


# ----------------------------------------------------------------------------- helpers
def _band_specs(ctx: StepContext) -> tuple[list[BandSpec], list[tuple[str, str]]]:
    """Band descriptions of the capture's mono cameras that have a response curve."""
    bands, qc = [], []
    for name in ctx.rig.bands():
        if not ctx.capture.has(name):
            continue
        try:
            bands.append(BandSpec.from_camera(name, ctx.rig.cameras[name]))
        except RadiometryUnavailable as exc:
            qc.append((exc.reason, str(exc)))
    return bands, qc


def _crop(image: np.ndarray, crop: list[int] | None) -> np.ndarray:
    if crop is None:
        return image
    x0, y0, x1, y1 = crop
    return image[y0:y1, x0:x1]


def _frame_crop(ctx: StepContext) -> list[int] | None:
    """The crop of the registered master frame, when the register step ran."""
    meta = ctx.upstream_meta.get("register")
    return None if meta is None else meta.get("crop")


def _brf_stack(ctx: StepContext) -> np.ndarray:
    """The brf step's pages as an H x W x C stack."""
    return np.stack(ctx.product("brf"), axis=-1)


def load_panel(cfg) -> PanelConfig | None:
    """The campaign's panel description (``paths.panel``), or None."""
    path = cfg.resolve(cfg.paths.panel)
    return PanelConfig.load(path) if path is not None and path.is_file() else None


def weather_context(weather: pd.DataFrame | None) -> dict[str, list] | None:
    """The weather table as JSON-able columns (it enters the cache key of the steps using it)."""
    if weather is None or weather.empty:
        return None
    return {c: weather[c].tolist() for c in weather.columns}


def campaign_context(panel_cfg, panel_results, campaign, params) -> dict[str, Any]:
    """Campaign-level inputs of the canopy captures, from the panel captures' results.

    ``panels``: one observation per panel capture (reference-target DN, exposure, band
    reflectance, measured BRF); ``panel_corrections``: per local date, the correction factors
    of SPEC §5 (start = first, end = last panel capture of the date).
    """
    obs = []
    for res in panel_results:
        meta = res.meta.get("panel")
        if meta:
            obs.append(meta)
    obs.sort(key=lambda o: o["time"])
    rp: RadiometryParams = params.get("radiometry") or RadiometryParams()
    by_date: dict[str, list[dict]] = {}
    for o in obs:
        by_date.setdefault(o["date"], []).append(o)
    corrections = {}
    for date, items in by_date.items():
        start, end = items[0], items[-1]
        corr = panel_correction(
            start["measured_brf"] or None,
            end["measured_brf"] if len(items) > 1 else None,
            start["reflectance"],
            rp.panel_tolerance,
        )
        corrections[date] = corr.as_dict()
    return {
        "panel_config": panel_cfg,
        "panels": obs,
        "panel_corrections": corrections,
        "weather": weather_context(campaign.weather),
    }


def _observation(o: dict) -> PanelObservation:
    return PanelObservation(
        o["capture_id"],
        datetime.fromisoformat(o["time"]),
        o["target_dn"],
        o["exposure_s"],
        o["reflectance"],
    )


# ------------------------------------------------------------------------------- steps
#: Organ of each stereo trait in the trait table.
_STEREO_ORGANS = {
    "height_median": "plant",
    "height_p75": "plant",
    "height_p95": "plant",
    "height_mean": "plant",
    "plausible_height_pct": "plant",
    "canopy_distance": "plant",
    "leaf_angle_mean": "leaves",
    "ear_top_height": "ears",
}


def stereo_step(ctx: StepContext) -> StepOutput:
    """Depth, height and 3-D traits from the RGB pair (SPEC §2), in the left camera's grid.

    Rasters go to ``<left>/depth.tif`` and ``<left>/height.tif``; when the capture has no
    master camera the left camera is the reference frame and they are also written as
    ``depth.tif`` / ``height.tif``.
    """
    p: StereoParams = ctx.params  # type: ignore[assignment]
    rig, cap = ctx.rig, ctx.capture
    left_name, right_name = rig.stereo.left, rig.stereo.right
    left, right = ctx.image(left_name), ctx.image(right_name)
    cams = rig_cameras(rig)
    try:
        res = stereo_capture(
            left,
            right,
            cams[left_name],
            cams[right_name],
            p,
            channel_gains=rig.cameras[left_name].channel_gains,
        )
    except StereoInputError as exc:
        raise InputError(f"stereo_{exc.reason}", str(exc)) from exc
    out = StepOutput()
    # the runner's ears step computes ear_top_height: no ear mask here is the normal case
    min_agree = p.leaf_angle_min_agreement
    out.qc.extend(
        _stereo_qc(q, min_agree, res.ground_distance_m) for q in res.qc if q != "no_ear_mask"
    )
    out.rasters[f"{left_name}/depth"] = res.depth
    out.rasters[f"{left_name}/height"] = res.height
    master = resolve_role("master", rig)
    if master is None or not cap.has(master):
        out.rasters["depth"] = res.depth
        out.rasters["height"] = res.height
        h, w = res.depth.shape
        out.frame = {"reference": left_name, "crop": [0, 0, int(w), int(h)]}
    method = (
        f"sgbm(block={p.block_size or 'auto'},uniqueness={p.uniqueness_ratio},"
        f"bin={p.binning},fill={p.fill},ground={res.ground_method},"
        f"mask={res.plant_mask_source})"
    )
    for name, (value, unit) in res.traits.items():
        out.traits.append(
            TraitValue(_STEREO_ORGANS.get(name, "plant"), name, float(value), unit, method)
        )
    la = res.leaf_angles
    out.meta = {
        "ground_distance_m": res.ground_distance_m,
        "ground_method": res.ground_method,
        "plant_mask_source": res.plant_mask_source,
        "canopy_distance_m": res.traits.get("canopy_distance", (float("nan"), "m"))[0],
        "plausible_height_pct": res.traits.get("plausible_height_pct", (0.0, "%"))[0],
        "leaf_angle_histogram": {
            "bin_edges_deg": la.bin_edges_deg.tolist(),
            "fractions": la.fractions.tolist(),
        },
    }
    return out


def _left_depth_to_master(depth_left: np.ndarray, left, master, params) -> np.ndarray:
    """Master-frame depth map from the stereo depth of the left camera (z-buffered)."""
    ok = np.isfinite(depth_left)
    grid = left.pixel_grid()[ok.ravel()]
    rays = left.rays(grid)  # unit rays in the rig frame
    axis = left.R[:, 2]  # the left camera's optical axis in the rig frame
    z = depth_left[ok].astype(float)
    points = left.C + rays * (z / (rays @ axis))[:, None]
    return depth_from_points(points, master, params)


_DDTM: dict[str, dict] = {}


def _ddtm_models(rig) -> dict:
    """Target-calibrated DDTM models of the rig (``rig.toml`` ``ddtm``), read once."""
    key = f"{rig.source}:{rig.ddtm}"
    if key not in _DDTM:
        _DDTM[key] = load_ddtm(rig)
    return _DDTM[key]


def register_step(ctx: StepContext) -> StepOutput:
    """Align every slave onto the master, crop to the common zone (SPEC §4).

    With the stereo depth the ``depth`` strategy warps each pixel through the calibrated
    poses; otherwise the strategy's stand-in methods run. Depth and height are written in the
    cropped master frame.
    """
    p: RegistrationParams = ctx.params  # type: ignore[assignment]
    rig, cap = ctx.rig, ctx.capture
    master = rig.master
    master_img = ctx.image(master)
    out = StepOutput()
    cams = rig_cameras(rig)
    rgb = [n for n, c in rig.cameras.items() if c.kind == "rgb" and cap.has(n)]
    # the RGB camera nearest the master stands for the pair (SPEC §4)
    nearest_rgb = min(rgb, key=lambda n: float(np.linalg.norm(cams[n].C)), default=None)
    slaves: dict[str, np.ndarray] = {}
    for name, cam in rig.cameras.items():
        if name == master or not cap.has(name) or (cam.kind == "rgb" and name != nearest_rgb):
            continue
        try:
            slaves[name] = ctx.image(name)
        except InputError as exc:
            out.qc.append((exc.reason, exc.message))
    depth = None
    left = rig.stereo.left if rig.stereo is not None else None
    plausible = ctx.upstream_meta.get("stereo", {}).get("plausible_height_pct", 0.0)
    if (
        left is not None
        and ctx.has_product(f"{left}/depth")
        and (plausible < p.depth.min_plausible_height_pct)
    ):
        out.qc.append(
            (
                "stereo_depth_unused",
                f"stereo plausible heights {plausible:.0f} % < "
                f"{p.depth.min_plausible_height_pct:g} %: depth not used for registration",
            )
        )
    elif left is not None and ctx.has_product(f"{left}/depth"):
        depth = _left_depth_to_master(
            ctx.product(f"{left}/depth"), cams[left], cams[master], p.depth
        )
    kinds = {n: c.kind for n, c in rig.cameras.items()}
    full_scale = {n: c.max_dn for n, c in rig.cameras.items() if c.max_dn is not None}
    distance = None
    if depth is None:
        distance = ctx.upstream_meta.get("stereo", {}).get("canopy_distance_m")
        if distance is None or not np.isfinite(distance):
            distance = p.default_distance_m
            out.qc.append(
                (
                    "distance_default",
                    f"no stereo canopy distance: DDTM at the configured {distance:g} m",
                )
            )
    res = register_capture(
        master_img,
        slaves,
        cams,
        p,
        depth=depth,
        master_name=master,
        distance_m=distance,
        ddtm=_ddtm_models(rig),
        kinds=kinds,
        full_scale=full_scale,
    )
    x0, y0, x1, y1 = (int(v) for v in res.crop)
    out.frame = {"reference": master, "crop": [x0, y0, x1, y1]}
    slaves_meta = {}
    for name, reg in res.slaves.items():
        if reg.qc:  # one entry per slave: the capture-level code with the slave's reason
            kind = "registration_flagged" if reg.flagged else "registration_fallback"
            out.qc.append((f"{kind}:{name}", f"{name}: {reg.qc}"))
        aligned = res.cropped(name)
        if aligned is not None:
            out.rasters[f"aligned_{name}"] = aligned.astype(np.float32)
        slaves_meta[name] = {
            "method": reg.method,
            "qc": reg.qc,
            "seconds": round(reg.seconds, 3),
            "plant_mask_error_pct": reg.plant_mask_error_pct,
            "attempts": [
                {"method": a.method, "ok": a.ok, "reason": a.reason, "seconds": round(a.seconds, 3)}
                for a in reg.attempts
            ],
        }
    written = {code for code, _ in out.qc}
    out.qc.extend((q, q) for q in res.qc if q not in written)
    if depth is not None:
        d = depth[y0:y1, x0:x1]
        out.rasters["depth"] = d
        ground = ctx.upstream_meta.get("stereo", {}).get("ground_distance_m")
        if ground is not None:
            # the ground plane's distance from the master = the left camera's + its offset
            out.rasters["height"] = (float(ground) + float(cams[left].C[2]) - d).astype(np.float32)
    # the ear mask found on the RGB camera, carried into the master frame by its transform
    ears_key = f"{nearest_rgb}/ears"
    reg_rgb = res.slaves.get(nearest_rgb) if nearest_rgb else None
    if ctx.has_product(ears_key) and reg_rgb is not None and reg_rgb.transform is not None:
        warped = reg_rgb.transform.warp(ctx.product(ears_key).astype(np.float32))
        out.rasters["ears_mask"] = (np.nan_to_num(warped[y0:y1, x0:x1]) >= 0.5).astype(np.uint8)
    for name, reg in res.slaves.items():
        if reg.plant_mask_error_pct is not None:
            out.traits.append(
                TraitValue(
                    "plant",
                    "plant_mask_error",
                    reg.plant_mask_error_pct,
                    "%",
                    f"register_{res.strategy}(slave={name})",
                )
            )
    fusion = None
    if res.fused is not None and res.fused.plant_mask.shape == (y1 - y0, x1 - x0):
        out.rasters["fused_mask"] = res.fused.plant_mask.astype(np.uint8)
        fusion = {"erosion_px": res.fused.erosion_px, "window_px": res.fused.window_px}
    out.meta = {
        "crop": [x0, y0, x1, y1],
        "fusion": fusion,
        "strategy": res.strategy,
        "distance_m": res.distance_m,
        "seconds": round(res.seconds, 3),
        "slaves": slaves_meta,
    }
    return out


def _stereo_qc(flag: str, min_agreement: float, ground_m: float) -> tuple[str, str]:
    """(reason, message) of one stereo qc flag: the reason is the flag's code, the message
    says what happened and what to do (``min_agreement``: ``[stereo]
    leaf_angle_min_agreement``; ``ground_m``: the ground distance used, m)."""
    code, _, value = flag.partition(":")
    if code == "ground_distance" and value == "nominal":
        return code, (
            f"too little soil visible for the ground estimate: ground = [stereo] "
            f"ground_fallback_distance_m ({ground_m:.3f} m)"
        )
    if code == "ground_distance":
        return code, (
            f"too little soil visible for the ground estimate: ground = {value} of all depths "
            f"({ground_m:.3f} m), unreliable in a closed canopy; set [stereo] "
            "ground_fallback_distance_m to the platform's nominal height"
        )
    if code == "leaf_angle_noise_dominated" and value == "nan":
        return code, (
            "too few neighbouring leaf-plane fits to tell leaf shape from stereo noise: "
            "leaf_angle_mean may be noise"
        )
    if code == "leaf_angle_noise_dominated":
        return code, (
            f"neighbouring leaf-plane fits agree at {value} (< [stereo] "
            f"leaf_angle_min_agreement = {min_agreement:g}): leaf_angle_mean is "
            "dominated by stereo noise"
        )
    ranges = {
        "disparity_range_widened": "the disparity histogram piled up at the range's limit "
        "(objects nearer than the range covered); raise [stereo] num_disparities if this is "
        "frequent",
        "disparity_range_clamped": "the matching grid is narrower than the range; lower the "
        "binning",
    }
    if code in ranges:
        before, _, after = value.partition("->")
        return code, f"disparity range {before} -> {after} px: {ranges[code]}"
    messages = {
        "leaf_angle_unavailable": "too few leaf pixels with depth for the leaf-plane fits",
        "no_plant_mask": "no plant mask: every pixel counts as plant",
        "too_few_plant_heights": "too few plant pixels with a height for the height traits",
    }
    if code in messages:
        return code, messages[code]
    return (flag.split("->")[0] if "->" in flag else flag), flag


def _ears_qc(flag: str, default_distance_m: float) -> tuple[str, str]:
    """(reason, message) of one ear-step qc flag (``default_distance_m``: ``[ears]
    default_ear_distance_m``)."""
    code, _, value = flag.partition(":")
    if code == "ear_masks_rejected":
        ears = "1 detected ear" if value == "1" else f"{value} detected ears"
        return code, (
            f"{ears} got no ear-like mask in their box (the Fig. 20 rejection "
            "rule, [ears] min_fill ... max_centroid_offset): counted, but left out of the ear "
            "mask and ear_ratio"
        )
    if code == "ear_distance_default":
        why = {"no_stereo": "no stereo depth", "few_ear_depths": "too few ears with a depth"}
        return code, (
            f"{why.get(value, value)}: ear_density uses the footprint at [ears] "
            f"default_ear_distance_m = {default_distance_m:g} m"
        )
    if code == "ear_bit_depth_guessed":
        return code, (
            f"the RGB camera's bit depth is not in rig.toml: {value} bits assumed from the "
            "image's maximum for the 8-bit conversion"
        )
    return code, flag


def ears_step(ctx: StepContext) -> StepOutput:
    """Wheat ears on the RGB camera (SPEC §3): detection by tiles, masks, corrected count,
    ears per m² at the stereo ear depth, ear-top height from the stereo height map."""
    p: EarParams = ctx.params  # type: ignore[assignment]
    model = resolve_model_path(p.model_path)
    if model is None:
        raise StepSkipped("no_ear_model", "no ear model configured ([ears] model_path)")
    rig = ctx.rig
    name = resolve_role("rgb", rig)
    cam = rig.cameras[name]
    rgb = ctx.image(name)
    try:
        detector = _detector(p)
    except EarModelError as exc:
        raise InputError("ear_model", str(exc)) from exc
    depth = ctx.product(f"{name}/depth") if ctx.has_product(f"{name}/depth") else None
    hfov, vfov = cam.fov_deg
    _, _, too_coarse = resolution_check(rgb.shape[1], hfov, p, depth)
    if too_coarse:
        raise StepSkipped("ear_resolution_too_low", f"{name}: {too_coarse}")
    res = ears_capture(
        rgb, detector, p, depth, hfov_deg=hfov, vfov_deg=vfov, bit_depth=cam.bit_depth
    )
    out = StepOutput()
    out.qc.extend(_ears_qc(q, p.default_ear_distance_m) for q in res.qc)
    out.rasters[f"{name}/ears"] = res.mask.astype(np.uint8)
    out.files["ears"] = {"frame": name, **res.summary()}
    method = (
        f"{p.adapter}(model={model.name},tiling={p.tiling},"
        f"merge={p.merge_method},masks={res.mask_method})"
    )
    out.traits.append(TraitValue("ears", "ear_count", float(res.corrected_count), "ears", method))
    out.traits.append(
        TraitValue(
            "ears",
            "ear_density",
            res.density.density_m2,
            "ears m-2",
            f"eq9_footprint(distance={res.density.source})",
        )
    )
    if ctx.has_product(f"{name}/height") and res.n_objects:
        top = ear_top_height(ctx.product(f"{name}/height"), res.mask)
        if np.isfinite(top):
            out.traits.append(
                TraitValue("ears", "ear_top_height", float(top), "m", "mean_of_ear_p95_height")
            )
    return out


_DETECTORS: dict[str, Any] = {}


def _detector(p: EarParams):
    """One detector per worker process and model (loading an ONNX model takes time)."""
    key = p.model_dump_json()
    if key not in _DETECTORS:
        _DETECTORS[key] = make_detector(p)
    return _DETECTORS[key]


def panel_step(ctx: StepContext) -> StepOutput:
    """Reference-target DN of a panel capture (SPEC §5), and the BRF it measures with its
    own ILS record: the inputs of the per-date correction and of the ILS-less captures."""
    panel = ctx.context.get("panel_config")
    if panel is None:
        raise StepSkipped("no_panel_toml", "the campaign has no paths.panel: panel unused")
    bands, qc = _band_specs(ctx)
    images = {b.name: ctx.image(b.name) for b in bands}
    cap = ctx.capture
    obs = observe_panel(images, cap.exposures, bands, panel, cap.capture_id, cap.time)
    if not obs.target_dn:
        raise InputError(
            "panel_not_found",
            f"capture {cap.capture_id}: the panel's ArUco "
            f"marker {panel.marker_id} was found in no band",
        )
    out = StepOutput(qc=qc)
    missing = [b.name for b in bands if b.name not in obs.target_dn]
    if missing:
        out.qc.append(
            (
                "panel_not_found:" + ",".join(missing),
                "panel or its reference target not usable in " + ", ".join(missing),
            )
        )
    measured: dict[str, float] = {}
    try:
        irr = ils_band_irradiance(cap.ils(), bands)
        measured = panel_measured_brf(obs, bands, irr)
    except (InputError, RadiometryUnavailable) as exc:
        out.qc.append((getattr(exc, "reason", "no_ils"), str(exc)))
    for b in bands:
        if b.name in measured:
            out.traits.append(
                TraitValue(
                    "image",
                    f"panel_brf_{b.band_nm:g}",
                    measured[b.name],
                    "1",
                    f"panel_reference_target({panel.reference_target},ils_irradiance)",
                )
            )
    out.meta = {
        "capture_id": cap.capture_id,
        "time": cap.time.isoformat(),
        "date": cap.time.astimezone(ZoneInfo(ctx.timezone)).date().isoformat(),
        "target_dn": obs.target_dn,
        "exposure_s": obs.exposure_s,
        "reflectance": obs.reflectance,
        "measured_brf": measured,
    }
    return out


def brf_step(ctx: StepContext) -> StepOutput:
    """BRF maps of every band in the master frame (SPEC §5): inverse response, ILS band
    irradiance (or the nearest panel capture), per-date panel correction; sun and sky."""
    p: RadiometryParams = ctx.params  # type: ignore[assignment]
    cap, rig = ctx.capture, ctx.rig
    bands, qc = _band_specs(ctx)
    out = StepOutput(qc=qc)
    crop = _frame_crop(ctx)
    dn: dict[str, np.ndarray] = {}
    for b in bands:
        if b.name == rig.master:
            dn[b.name] = _crop(ctx.image(b.name), crop)
        elif ctx.has_product(f"aligned_{b.name}"):
            dn[b.name] = ctx.product(f"aligned_{b.name}")
        else:
            out.qc.append(
                (
                    f"not_registered:{b.name}",
                    f"{b.name} is not registered to the master: left out of the BRF",
                )
            )
    if rig.master not in dn:
        raise InputError(
            f"no_response_curve:{rig.master}", f"{rig.master} has no response curve: no BRF"
        )
    ils = None
    try:
        ils = cap.ils()
    except InputError as exc:
        out.qc.append((exc.reason, exc.message))
    panels = [_observation(o) for o in ctx.context.get("panels", [])]
    date = cap.time.astimezone(ZoneInfo(ctx.timezone)).date().isoformat()
    corr_d = ctx.context.get("panel_corrections", {}).get(date) if p.panel_correction else None
    corr = PanelCorrection(**corr_d) if corr_d else None
    used = [b for b in bands if b.name in dn]
    exposures = {b.name: cap.exposure(b.name) for b in used}
    try:
        res = reflectance(dn, exposures, used, cap.time, ils, panels, corr, p, ctx.timezone)
    except RadiometryUnavailable as exc:
        raise InputError(exc.reason, str(exc)) from exc
    out.qc.extend(brf_qc_messages(res.qc))
    out.rasters["brf"] = [res.brf[..., i] for i in range(res.brf.shape[2])]
    h, w = res.brf.shape[:2]
    x0, y0 = (crop[0], crop[1]) if crop else (0, 0)
    out.frame = {
        "reference": rig.master,
        "crop": [x0, y0, x0 + w, y0 + h],
        "bands": list(res.bands),
        "band_nm": list(res.band_nm),
    }
    sky = sky_conditions(
        cap.time,
        cap.site.latitude,
        cap.site.longitude,
        cap.site.elevation_m,
        ils,
        tuple(rig.ils.range_nm),
        p,
    )
    if sky.qc:
        out.qc.append(
            (
                sky.qc,
                f"sun elevation {sky.sun_elevation_deg:.1f}° under direct sun: "
                "BRF not comparable with other captures",
            )
        )
    out.traits.append(
        TraitValue("image", "sun_zenith", sky.sun_zenith_deg, "deg", "pvlib_spa_apparent_zenith")
    )
    if np.isfinite(sky.cloudiness_index):
        out.traits.append(
            TraitValue(
                "image",
                "cloudiness_index",
                sky.cloudiness_index,
                "1",
                f"ct_eq16(E0={p.solar_constant_w_m2:g}W/m2,range={rig.ils.range_nm[0]:g}-"
                f"{rig.ils.range_nm[1]:g}nm)",
            )
        )
    method = f"brf_inverse_response(irradiance={res.source},panel_correction={corr is not None})"
    for i, nm in enumerate(res.band_nm):
        page = res.brf[..., i]
        out.traits.append(
            TraitValue("image", f"brf_{nm:g}", float(np.nanmedian(page)), "1", method)
        )
    out.meta = {
        "bands": list(res.bands),
        "band_nm": list(res.band_nm),
        "e_band_w_m2": res.e_band_w_m2,
        "irradiance_source": res.source,
        "panel_correction": corr_d,
        "cloudiness_index": sky.cloudiness_index,
        "sun_zenith_deg": sky.sun_zenith_deg,
        "strong_sun": sky.strong_sun,
    }
    return out


def organs_step(ctx: StepContext) -> StepOutput:
    """Organ labels (0 soil, 1 leaf, 2 ear), sunlit and damaged leaves (SPEC §5).

    With BRF: the 800-nm threshold (plus the blue / ExR tests under strong sun), Otsu
    sunny/shady split and NDVI damage. Without: the plant mask of the ``plant`` step.
    """
    p: OrganParams = ctx.params  # type: ignore[assignment]
    out = StepOutput()
    ears = ctx.product("ears_mask").astype(bool) if ctx.has_product("ears_mask") else None
    if ctx.has_product("brf"):
        meta = ctx.upstream_meta["brf"]
        stack = _brf_stack(ctx)
        rgb_name = ctx.rig.rgb_camera()
        rgb = (
            ctx.product("aligned_" + rgb_name)
            if rgb_name and ctx.has_product("aligned_" + rgb_name)
            else None
        )
        gains = ctx.rig.cameras[rgb_name].channel_gains if rgb_name else None
        if rgb is not None and gains is not None:
            rgb = relative_rgb(rgb, gains)  # the Excess Red re-test is on relative reflectance
        ct = meta.get("cloudiness_index")
        masks = organ_masks(stack, meta["band_nm"], p, ct if ct is not None else None, rgb, ears)
        out.qc.extend((q, q) for q in masks.qc)
        labels, sunlit, damage = masks.labels, masks.sunlit, masks.damage
        method = (
            f"brf800_{masks.nir_threshold.method}(threshold={masks.nir_threshold.value:.3f},"
            f"strong_sun_rule={masks.strong_sun_rule})"
        )
        out.rasters.update(sunlit=sunlit.astype(np.uint8), damage=damage.astype(np.uint8))
        out.traits.append(
            TraitValue(
                "image",
                "damage_ratio",
                float(damage.mean()),
                "fraction",
                f"ndvi_lt(sunny={p.damage_ndvi:g},shady="
                f"{p.damage_ndvi if p.damage_ndvi_shady is None else p.damage_ndvi_shady:g})",
            )
        )
    elif ctx.has_product("plant"):
        plant = ctx.product("plant").astype(bool)
        labels = plant.astype(np.uint8)
        if ears is not None and ears.shape == plant.shape:
            labels[ears] = 2
        method = ctx.upstream_meta.get("plant", {}).get("method", "plant_step_mask")
    else:
        raise StepSkipped("no_plant_mask", "no BRF and no plant mask")
    out.rasters["labels"] = labels.astype(np.uint8)
    out.traits.append(
        TraitValue("image", "leaf_ratio", float((labels == 1).mean()), "fraction", method)
    )
    if ears is not None:
        out.traits.append(
            TraitValue("image", "ear_ratio", float((labels == 2).mean()), "fraction", method)
        )
    return out


def _cwsi_traits(ctx: StepContext, temperature, sunny, brf_meta, p: TraitParams):
    """CWSI of the sunny leaves (SPEC §6): Jones (1999) wet/dry references from the weather of
    the 5 min before the capture."""
    weather = ctx.context.get("weather")
    tp = p.thermal
    if not weather or np.count_nonzero(sunny) < p.min_organ_pixels:
        return []
    try:
        t_leaf = th.sunny_leaf_temperature_c(temperature, sunny, tp)
        mean = th.weather_window(pd.DataFrame(weather), ctx.capture.time, tp.window_min)
        t_wet, t_dry = th.reference_temperatures(mean, brf_meta["sun_zenith_deg"], tp)
    except th.ThermalInputError as exc:
        ctx.warnings.append((f"thermal_{exc.reason}", str(exc)))
        return []
    value = float(th.cwsi(t_leaf, t_wet, t_dry))
    method = (
        f"cwsi_jones1999(window={tp.window_min:g}min,absorbance={tp.leaf_absorbance:g},"
        f"wind_factor={tp.wind_factor:g},leaf={tp.leaf_length_m:g}m,"
        f"t_wet={t_wet:.2f},t_dry={t_dry:.2f})"
    )
    return [TraitValue("sunny_leaves", "cwsi", value, "1", method)]


def _fused_inputs(
    ctx: StepContext, p: TraitParams, stack: np.ndarray, masks: dict[str, np.ndarray]
) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    """The registration's fused products applied to the per-organ band statistics.

    Organ masks (not ``image``) are intersected with the common eroded plant mask (pixels
    every aligned band sees, away from plant edges where a residual misregistration mixes
    soil and leaf), and the BRF stack is averaged over the strategy's window on those
    pixels (thesis Ch. VI §5.5). An organ left with fewer than ``min_organ_pixels`` keeps its
    own mask. Returns the stack, the masks and a tag for the trait's method.
    """
    fusion = ctx.upstream_meta.get("register", {}).get("fusion")
    if not p.use_fused_products or not fusion or not ctx.has_product("fused_mask"):
        return stack, masks, ""
    fm = ctx.product("fused_mask").astype(bool)
    if fm.shape != stack.shape[:2]:
        return stack, masks, ""
    from phenofuse.register.fusion import local_mean

    window = int(fusion.get("window_px", 1))
    if window > 1:
        stack = local_mean(stack, fm, window)
    out = dict(masks)
    for organ, m in masks.items():
        if organ == "image":
            continue
        common = m & fm
        if np.count_nonzero(common) >= p.min_organ_pixels:
            out[organ] = common
    return stack, out, f"[fused(erosion={fusion.get('erosion_px')}px,window={window}px)]"


def traits_step(ctx: StepContext) -> StepOutput:
    """Per-organ BRF medians and vegetation indices (SPEC §6)."""
    p: TraitParams = ctx.params  # type: ignore[assignment]
    out = StepOutput()
    labels = ctx.product("labels")
    meta = ctx.upstream_meta["brf"]
    stack = _brf_stack(ctx)
    masks = {
        "image": np.ones(labels.shape, bool),
        "plant": labels > 0,
        "leaves": labels == 1,
        "ears": labels == 2,
    }
    if ctx.has_product("sunlit"):
        sunlit = ctx.product("sunlit").astype(bool)
        masks["sunny_leaves"] = sunlit & (labels == 1)
        masks["shady_leaves"] = ~sunlit & (labels == 1)
    band_nm = list(meta["band_nm"])
    organ_stack, masks, fused_tag = _fused_inputs(ctx, p, stack, masks)
    thermal = resolve_role("thermal", ctx.rig)
    temperature = None
    if thermal is not None and ctx.has_product(f"aligned_{thermal}"):
        temperature = ctx.product(f"aligned_{thermal}")
        if temperature.shape != labels.shape:
            temperature = None
    if temperature is not None and "sunny_leaves" in masks:
        out.traits.extend(_cwsi_traits(ctx, temperature, masks["sunny_leaves"], meta, p))
    for organ, m in masks.items():
        if (
            temperature is not None
            and organ != "image"
            and np.count_nonzero(m) >= p.min_organ_pixels
        ):
            out.traits.append(
                TraitValue(
                    organ,
                    "temperature",
                    organ_median(temperature, m),
                    "°C",
                    f"median_registered_{thermal}_over_organ_mask",
                )
            )
        if organ != "image" and np.count_nonzero(m) < p.min_organ_pixels:
            continue
        if organ != "image":  # image-level BRF comes from the brf step
            for i, nm in enumerate(band_nm):
                out.traits.append(
                    TraitValue(
                        organ,
                        f"brf_{nm:g}",
                        organ_median(organ_stack[..., i], m),
                        "1",
                        f"median_brf_over_organ_mask{fused_tag}",
                    )
                )
        for name in p.indices:
            idx = INDICES[name]
            # the image-level index uses the bands as they are (all pixels, no fusion)
            values = compute_index(idx, stack if organ == "image" else organ_stack, band_nm)
            if values is None:
                continue
            tag = "" if organ == "image" else fused_tag
            out.traits.append(
                TraitValue(organ, name, organ_median(values, m), "1", f"median({idx.formula}){tag}")
            )
    return out


#: The pipeline, in execution order.
STEPS: tuple[Step, ...] = (
    Step(
        name="stereo",
        func=stereo_step,
        sensors=(("stereo_left", "stereo_right"),),
        section="stereo",
        outputs=("<left>/depth", "<left>/height"),
        version="3",
        description="SGBM depth and height in the left RGB grid; height_*, leaf_angle_mean, "
        "plausible_height_pct, canopy_distance",
    ),
    Step(
        name="ears",
        func=ears_step,
        sensors=(("rgb",),),
        uses=("stereo",),
        section="ears",
        outputs=("<rgb>/ears", "ears.json"),
        version="5",
        description="ear detection (ONNX), masks, ear_count, ear_density, ear_top_height",
    ),
    Step(
        name="register",
        func=register_step,
        sensors=(("master",),),
        uses=("stereo", "ears"),
        section="registration",
        outputs=("aligned_<sensor>", "depth", "height", "fused_mask"),
        version="4",
        description="every slave aligned on the 800-nm master, cropped to the common zone; "
        "depth/height in the master frame; the common eroded plant mask (fused_mask)",
    ),
    Step(
        name="plant",
        func=plant_step,
        sensors=(("master",), ("rgb",)),
        uses=("register",),
        section="plant",
        outputs=("plant",),
        version="2",
        description="plant/background mask (800-nm histogram minimum, or RGB Excess Red) and "
        "plant_ratio, green_ratio",
    ),
    Step(
        name="panel",
        func=panel_step,
        sensors=(("master",),),
        kinds=("panel",),
        context=("panel_config",),
        version="1",
        description="reference-target DN and BRF of panel captures (per-date correction)",
    ),
    Step(
        name="brf",
        func=brf_step,
        sensors=(("master",),),
        uses=("register",),
        section="radiometry",
        outputs=("brf",),
        context=("panels", "panel_corrections"),
        version="2",
        description="BRF per band (inverse response, ILS or panel irradiance, date correction),"
        " sun_zenith, cloudiness_index, brf_<nm>",
    ),
    Step(
        name="organs",
        func=organs_step,
        sensors=(("master",), ("rgb",)),
        uses=("brf", "plant", "ears", "register"),
        section="organs",
        outputs=("labels", "sunlit", "damage"),
        version="2",
        description="labels (soil/leaf/ear), sunlit and damaged leaves; leaf_ratio, ear_ratio, "
        "damage_ratio",
    ),
    Step(
        name="traits",
        func=traits_step,
        sensors=(("master",),),
        needs=("brf", "organs"),
        uses=("register",),
        section="traits",
        context=("weather",),
        version="2",
        description="BRF, vegetation indices (ndvi, ndre, cirededge) and temperature per organ "
        "(on the registration's fused products)",
    ),
)


def step_by_name(name: str, steps: tuple[Step, ...] = STEPS) -> Step:
    """The declared step of that name (raises KeyError listing the names)."""
    for s in steps:
        if s.name == name:
            return s
    raise KeyError(f"unknown step {name!r}; steps: {', '.join(s.name for s in steps)}")
