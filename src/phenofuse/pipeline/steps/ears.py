"""``ears``: wheat ears on the RGB camera: detection, masks, count, density, ear-top height."""

from __future__ import annotations

from typing import Any

import numpy as np

from phenofuse.ears import EarModelError, EarParams, ears_capture, make_detector
from phenofuse.ears.density import resolution_check
from phenofuse.ears.qc import qc_record
from phenofuse.io.images import InputError
from phenofuse.params.ears import resolve_model_path
from phenofuse.pipeline.framework import (
    Step,
    StepContext,
    StepOutput,
    StepSkipped,
    TraitValue,
    resolve_role,
)
from phenofuse.stereo.descriptors import ear_top_height

_DETECTORS: dict[str, Any] = {}


def _detector(p: EarParams, model_digest: str):
    """One detector per worker process, model file content and parameters (loading an ONNX
    model takes time)."""
    key = model_digest + p.model_dump_json()
    if key not in _DETECTORS:
        _DETECTORS[key] = make_detector(p)
    return _DETECTORS[key]


def ears_step(ctx: StepContext) -> StepOutput:
    """Wheat ears on the RGB camera (docs/methods/ears.md): detection by tiles, masks,
    corrected count, ears per m² at the stereo ear depth, ear-top height from the stereo
    height map.

    The tiles follow ``[ears] tiling`` (default ``auto``: chosen from the image size and the
    ground sampling at the ear layer, from the stereo depth when there is one, else
    ``tiling_ground_sampling_mm``, else the image size alone; docs/methods/ears.md#tiling).
    The tiling used is in the ``ear_count`` method string and ``ears.json``; a forced tiling
    far from the detector's training scale gets the qc warning ``ear_tiling_misscaled``."""
    p: EarParams = ctx.params  # type: ignore[assignment]
    model = resolve_model_path(p.model_path)
    if model is None:
        raise StepSkipped(
            "no_ear_model",
            "no ear model configured ([ears] model_path)",
            fix='set [ears] model_path = "bundled" (the default) or the path of an ONNX model',
        )
    model = ctx.file(model)
    name = resolve_role("rgb", ctx.rig)
    cam = ctx.camera(name)
    rgb = ctx.image(name)
    try:
        detector = _detector(p, str(ctx.reads[f"file:{model}"]))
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
    out.qc.extend(qc_record(q, p.default_ear_distance_m) for q in res.qc)
    out.rasters[f"{name}/ears"] = res.mask.astype(np.uint8)
    out.files["ears"] = {"frame": name, **res.summary()}
    tiling = res.tiling.describe() if res.tiling is not None else p.tiling
    method = (
        f"{p.adapter}(model={model.name},tiling={tiling},"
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


STEP = Step(
    name="ears",
    func=ears_step,
    sensors=(("rgb",),),
    uses=("stereo",),
    section="ears",
    outputs=("<rgb>/ears", "ears.json"),
    version="6",
    traits=("ear_count", "ear_density", "ear_top_height"),
    description="ear detection (ONNX), masks, ear_count, ear_density, ear_top_height",
)
