"""``plant``: plant / background mask and plant ratio."""

from __future__ import annotations

import numpy as np

from phenofuse.config import PlantMaskParams
from phenofuse.io.images import InputError
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue, resolve_role
from phenofuse.pipeline.steps._common import crop, frame_crop
from phenofuse.qc import Qc
from phenofuse.segment.plant import nir_plant_mask, rgb_plant_mask


def _green_mask(ctx: StepContext, rgb: str, p: PlantMaskParams, out: StepOutput):
    """Excess Red mask of the RGB camera and its method string."""
    gains = ctx.camera(rgb).channel_gains
    mask, t, how = rgb_plant_mask(ctx.image(rgb), p.exr_threshold, gains, adaptive=p.exr_adaptive)
    method = f"excess_red_lt(threshold={t:.3g},{how},sensor={rgb})"
    if how != "relative_reflectance":
        out.qc.append(
            Qc(
                f"exr_on_digital_numbers:{rgb}",
                f"{rgb} has no channel_gains in rig.toml: Excess Red on raw digital numbers "
                f"with the {how} threshold {t:.3f} (the thesis' 0.05 holds on relative "
                "reflectance); green_ratio may be off once the canopy closes",
                fix=f"run 'phenofuse calibrate white-balance' for {rgb} on grey-card images",
            )
        )
    return mask, method


def plant_step(ctx: StepContext) -> StepOutput:
    """Plant / background mask and plant ratio (docs/methods/organs.md#plant-mask).

    With the master (800-nm) camera: threshold at the first local minimum of its histogram.
    Without it: Excess Red on the RGB camera.  When an RGB camera is present the green ratio
    (ExR < threshold on RGB) is reported too.
    """
    p: PlantMaskParams = ctx.params  # type: ignore[assignment]
    rig, cap = ctx.rig, ctx.capture
    out = StepOutput()
    master = resolve_role("master", rig)
    rgb = resolve_role("rgb", rig)
    green_mask, rgb_method = None, ""
    if rgb is not None and cap.has(rgb):
        try:
            green_mask, rgb_method = _green_mask(ctx, rgb, p, out)
        except InputError as exc:
            if master is None or not cap.has(master):
                raise
            out.qc.append(Qc(exc.reason, f"{exc.message}; no green_ratio"))
    nir = None
    if master is not None and cap.has(master):
        try:
            nir = crop(ctx.image(master), frame_crop(ctx))
        except InputError as exc:
            if green_mask is None:
                raise
            # degrade to the RGB mask rather than lose the capture's plant traits
            out.qc.append(Qc(exc.reason, f"{exc.message}; plant mask from {rgb} Excess Red"))
    if nir is not None:
        cam = ctx.camera(master)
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
                Qc(
                    f"plant_threshold_fallback:{master}",
                    f"no histogram minimum in the search window; Otsu threshold "
                    f"{thr.value:.1f} DN used",
                    fix="widen [plant] nir_search_range if the soil/plant valley lies outside",
                )
            )
            method = method.replace("nir_first_histogram_minimum", "nir_otsu_fallback")
        out.meta.update(
            method=method, plant_threshold_dn=thr.value, plant_threshold_method=thr.method
        )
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


STEP = Step(
    name="plant",
    func=plant_step,
    sensors=(("master",), ("rgb",)),
    uses=("register",),
    section="plant",
    outputs=("plant",),
    version="2",
    traits=("plant_ratio", "green_ratio"),
    description="plant/background mask (800-nm histogram minimum, or RGB Excess Red) and "
    "plant_ratio, green_ratio",
)
