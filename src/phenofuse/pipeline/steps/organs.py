"""``organs``: organ labels (soil / leaf / ear), sunlit and damaged leaves."""

from __future__ import annotations

import numpy as np

from phenofuse.pipeline.framework import Step, StepContext, StepOutput, StepSkipped, TraitValue
from phenofuse.pipeline.steps._common import brf_stack
from phenofuse.qc import Qc
from phenofuse.segment.organs import OrganParams, organ_masks
from phenofuse.segment.plant import relative_rgb


def _aligned_rgb(ctx: StepContext) -> np.ndarray | None:
    """The RGB camera registered on the master, on relative reflectance when its
    ``channel_gains`` are known (the Excess Red re-test holds there)."""
    name = ctx.rig.rgb_camera()
    if not name or not ctx.has_product("aligned_" + name):
        return None
    rgb = ctx.product("aligned_" + name)
    gains = ctx.camera(name).channel_gains
    return relative_rgb(rgb, gains) if gains is not None else rgb


def organs_step(ctx: StepContext) -> StepOutput:
    """Organ labels (0 soil, 1 leaf, 2 ear), sunlit and damaged leaves
    (docs/methods/organs.md).

    With BRF: the 800-nm threshold (plus the blue / ExR tests under strong sun), Otsu
    sunny/shady split and NDVI damage. Without: the plant mask of the ``plant`` step, with
    the ears step's mask as ears when it is in the same frame.
    """
    p: OrganParams = ctx.params  # type: ignore[assignment]
    out = StepOutput()
    ears = ctx.product("ears_mask").astype(bool) if ctx.has_product("ears_mask") else None
    if ctx.has_product("brf"):
        meta = ctx.upstream_meta["brf"]
        ct = meta.get("cloudiness_index")
        masks = organ_masks(brf_stack(ctx), meta["band_nm"], p, ct, _aligned_rgb(ctx), ears)
        out.qc.extend(Qc(q, q) for q in masks.qc)
        labels = masks.labels
        method = (
            f"brf800_{masks.nir_threshold.method}(threshold={masks.nir_threshold.value:.3f},"
            f"strong_sun_rule={masks.strong_sun_rule})"
        )
        out.rasters.update(
            sunlit=masks.sunlit.astype(np.uint8), damage=masks.damage.astype(np.uint8)
        )
        shady = p.damage_ndvi if p.damage_ndvi_shady is None else p.damage_ndvi_shady
        out.traits.append(
            TraitValue(
                "image",
                "damage_ratio",
                float(masks.damage.mean()),
                "fraction",
                f"ndvi_lt(sunny={p.damage_ndvi:g},shady={shady:g})",
            )
        )
    elif ctx.has_product("plant"):
        plant = ctx.product("plant").astype(bool)
        labels = plant.astype(np.uint8)
        method = ctx.upstream_meta.get("plant", {}).get("method", "plant_step_mask")
        rgb = ctx.rig.rgb_camera()
        if ears is None and rgb is not None and ctx.has_product(f"{rgb}/ears"):
            ears = ctx.product(f"{rgb}/ears").astype(bool)  # RGB-only: the plant frame
        if ears is not None and ears.shape == plant.shape:
            labels[ears & plant] = 2
        elif ears is not None:
            out.qc.append(
                Qc(
                    "ear_mask_other_frame",
                    f"the ear mask ({ears.shape[1]} x {ears.shape[0]} px) is not in the plant "
                    f"mask's frame ({plant.shape[1]} x {plant.shape[0]} px): no ear_ratio",
                )
            )
            ears = None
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


STEP = Step(
    name="organs",
    func=organs_step,
    sensors=(("master",), ("rgb",)),
    uses=("brf", "plant", "ears", "register"),
    section="organs",
    outputs=("labels", "sunlit", "damage"),
    version="3",
    traits=("leaf_ratio", "ear_ratio", "damage_ratio"),
    description="labels (soil/leaf/ear), sunlit and damaged leaves; leaf_ratio, ear_ratio, "
    "damage_ratio",
)
