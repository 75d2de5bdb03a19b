"""Every pipeline step, declared once, in the order the runner executes them.

A step function is glue: it fetches images and earlier products from the
:class:`~phenofuse.pipeline.framework.StepContext`, calls pure stage functions and returns a
:class:`~phenofuse.pipeline.framework.StepOutput`.  To add a step, write its function here and
append a :class:`~phenofuse.pipeline.framework.Step` to :data:`STEPS` (see
``docs/architecture.md``).
"""

from __future__ import annotations

import numpy as np

from phenofuse.config import PlantMaskParams
from phenofuse.io.images import InputError
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue, resolve_role
from phenofuse.segment.plant import exr_plant_mask, nir_plant_mask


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
    rgb_method = f"excess_red_lt(threshold={p.exr_threshold:g},sensor={rgb})"
    if rgb is not None and cap.has(rgb):
        try:
            green_mask = exr_plant_mask(ctx.image(rgb), p.exr_threshold)
        except InputError as exc:
            if master is None or not cap.has(master):
                raise
            out.qc.append((exc.reason, f"{exc.message}; no green_ratio"))
    nir = None
    if master is not None and cap.has(master):
        try:
            nir = ctx.image(master)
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
        out.meta["plant_threshold_dn"] = thr.value
        out.meta["plant_threshold_method"] = thr.method
        reference = master
    else:
        mask, method, reference = green_mask, rgb_method, rgb
    h, w = mask.shape
    out.rasters["labels"] = mask.astype(np.uint8)
    out.frame = {"reference": reference, "crop": [0, 0, int(w), int(h)]}
    out.traits.append(TraitValue("image", "plant_ratio", float(mask.mean()), "fraction", method))
    if green_mask is not None:
        out.traits.append(
            TraitValue("image", "green_ratio", float(green_mask.mean()), "fraction", rgb_method)
        )
    return out


#: The pipeline, in execution order.
STEPS: tuple[Step, ...] = (
    Step(
        name="plant",
        func=plant_step,
        sensors=(("master",), ("rgb",)),
        section="plant",
        outputs=("labels",),
        version="1",
        description="plant/background mask (800-nm histogram minimum, or RGB Excess Red) and "
        "plant_ratio, green_ratio",
    ),
)


def step_by_name(name: str, steps: tuple[Step, ...] = STEPS) -> Step:
    """The declared step of that name (raises KeyError listing the names)."""
    for s in steps:
        if s.name == name:
            return s
    raise KeyError(f"unknown step {name!r}; steps: {', '.join(s.name for s in steps)}")
