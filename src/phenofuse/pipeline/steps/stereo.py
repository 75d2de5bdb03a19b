"""``stereo``: depth, height and 3-D traits from the RGB pair, in the left camera's grid."""

from __future__ import annotations

from phenofuse.geometry import PinholeCamera
from phenofuse.io.images import InputError, encoding_of
from phenofuse.params.stereo import StereoParams
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue, resolve_role
from phenofuse.stereo.errors import StereoInputError
from phenofuse.stereo.measure import stereo_capture
from phenofuse.stereo.qc import qc_record

#: Organ of each stereo trait in the trait table.
ORGANS = {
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
    """Depth, height and 3-D traits from the RGB pair (docs/methods/stereo.md).

    Rasters go to ``<left>/depth.tif`` and ``<left>/height.tif``; when the capture has no
    master camera the left camera is the reference frame and they are also written as
    ``depth.tif`` / ``height.tif``.
    """
    p: StereoParams = ctx.params  # type: ignore[assignment]
    rig, cap = ctx.rig, ctx.capture
    left_name, right_name = rig.stereo.left, rig.stereo.right
    left_cam, right_cam = ctx.camera(left_name), ctx.camera(right_name)
    left, right = ctx.image(left_name), ctx.image(right_name)
    try:
        res = stereo_capture(
            left,
            right,
            PinholeCamera.from_config(left_name, left_cam),
            PinholeCamera.from_config(right_name, right_cam),
            p,
            channel_gains=left_cam.channel_gains,
            srgb=encoding_of(left) == "srgb",
        )
    except StereoInputError as exc:
        raise InputError(f"stereo_{exc.reason}", str(exc)) from exc
    out = StepOutput()
    # the ears step computes ear_top_height: no ear mask here is the normal case
    out.qc.extend(
        qc_record(q, p.leaf_angle_min_agreement, res.ground_distance_m)
        for q in res.qc
        if q != "no_ear_mask"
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
        out.traits.append(TraitValue(ORGANS.get(name, "plant"), name, float(value), unit, method))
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


STEP = Step(
    name="stereo",
    func=stereo_step,
    sensors=(("stereo_left", "stereo_right"),),
    section="stereo",
    outputs=("<left>/depth", "<left>/height", "depth", "height"),
    version="5",
    traits=(
        "height_median",
        "height_p75",
        "height_p95",
        "height_mean",
        "leaf_angle_mean",
        "plausible_height_pct",
        "canopy_distance",
    ),
    description="SGBM depth and height in the left RGB grid; height_*, leaf_angle_mean, "
    "plausible_height_pct, canopy_distance",
)
