"""``traits``: per-organ BRF, vegetation indices, temperature and CWSI."""

from __future__ import annotations

import numpy as np
import pandas as pd

from phenofuse.config import TraitParams
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue, resolve_role
from phenofuse.pipeline.steps._common import brf_stack
from phenofuse.qc import Qc
from phenofuse.traits import INDICES, IndexBands, index_values, organ_median, resolve_index
from phenofuse.traits import thermal as th
from phenofuse.traits.fusion import fused_organ_inputs


def _cwsi_traits(ctx: StepContext, temperature, sunny, brf_meta, p: TraitParams):
    """CWSI of the sunny leaves (docs/methods/traits.md#cwsi): Jones (1999) wet/dry
    references from the weather of the minutes before the capture."""
    weather = ctx.context.get("weather")
    tp = p.thermal
    if not weather:
        ctx.warn(
            Qc(
                "no_weather:cwsi",
                "the campaign has no weather table: no cwsi (its wet and dry references need "
                "air temperature, humidity, wind and radiation)",
                "info",
                "add weather.csv and set [paths] weather (docs/data-format.md)",
            )
        )
        return []
    if np.count_nonzero(sunny) < p.min_organ_pixels:
        ctx.warn(
            Qc(
                "too_few_sunny_leaf_pixels:cwsi",
                f"fewer than [traits] min_organ_pixels = {p.min_organ_pixels} sunny-leaf "
                "pixels: no cwsi",
                "info",
            )
        )
        return []
    try:
        t_leaf = th.sunny_leaf_temperature_c(temperature, sunny, tp)
        mean = th.weather_window(pd.DataFrame(weather), ctx.capture.time, tp.window_min)
        t_wet, t_dry = th.reference_temperatures(mean, brf_meta["sun_zenith_deg"], tp)
    except th.ThermalInputError as exc:
        ctx.warn(Qc(f"thermal_{exc.reason}", str(exc)))
        return []
    value = float(th.cwsi(t_leaf, t_wet, t_dry))
    method = (
        f"cwsi_jones1999(window={tp.window_min:g}min,absorbance={tp.leaf_absorbance:g},"
        f"wind_factor={tp.wind_factor:g},leaf={tp.leaf_length_m:g}m,"
        f"t_wet={t_wet:.2f},t_dry={t_dry:.2f})"
    )
    return [TraitValue("sunny_leaves", "cwsi", value, "1", method)]


def _fused(ctx: StepContext, p: TraitParams, stack, masks):
    """Stack and masks on the registration's fused products, with the method tag."""
    fusion = ctx.upstream_meta.get("register", {}).get("fusion")
    if not p.use_fused_products or not fusion or not ctx.has_product("fused_mask"):
        return stack, masks, ""
    fm = ctx.product("fused_mask").astype(bool)
    if fm.shape != stack.shape[:2]:
        return stack, masks, ""
    n = int(np.count_nonzero(fm))
    if n < p.min_organ_pixels:
        # nothing to average on (leaves a few pixels wide, eroded away at a low resolution):
        # every organ would keep its own mask but read a window mean that is NaN everywhere
        ctx.warn(
            Qc(
                "fused_mask_too_small",
                f"the registration's fused plant mask holds {n} pixels (< [traits] "
                f"min_organ_pixels = {p.min_organ_pixels}): organ statistics on the organ "
                "masks and the BRF as they are, without fusion",
                "info",
                fix="image at a higher resolution, or lower the strategy's erosion_px",
            )
        )
        return stack, masks, ""
    window = int(fusion.get("window_px", 1))
    stack, masks = fused_organ_inputs(stack, masks, fm, window, p.min_organ_pixels)
    return stack, masks, f"[fused(erosion={fusion.get('erosion_px')}px,window={window}px)]"


def _temperature(ctx: StepContext, shape) -> tuple[np.ndarray | None, str | None]:
    """The registered thermal image in the labels' frame, or None with the reason in qc."""
    thermal = resolve_role("thermal", ctx.rig)
    if thermal is None:
        why = "the rig has no thermal camera"
    elif not ctx.has_product(f"aligned_{thermal}"):
        why = f"{thermal} is not registered on the master for this capture"
    elif ctx.product(f"aligned_{thermal}").shape != shape:
        why = f"the registered {thermal} image is not in the labels' frame"
    else:
        return ctx.product(f"aligned_{thermal}"), thermal
    ctx.warn(Qc("no_thermal:temperature", f"{why}: no temperature, no cwsi", "info"))
    return None, thermal


def _index_unavailable(bands: IndexBands) -> Qc:
    """``index_unavailable:<name>``, the message naming the missing role and its window."""
    return Qc(
        f"index_unavailable:{bands.index.name}",
        bands.unavailable_message(),
        "info",
        bands.unavailable_fix(),
    )


def traits_step(ctx: StepContext) -> StepOutput:
    """Per-organ BRF medians, vegetation indices and temperature (docs/methods/traits.md)."""
    p: TraitParams = ctx.params  # type: ignore[assignment]
    out = StepOutput()
    labels = ctx.product("labels")
    meta = ctx.upstream_meta["brf"]
    stack = brf_stack(ctx)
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
    organ_stack, masks, fused_tag = _fused(ctx, p, stack, masks)
    # each index on the rig's bands of its roles (docs/methods/traits.md#spectral-roles);
    # the image-level index uses the bands as they are (all pixels, no fusion)
    indices = {}
    for name in p.indices:
        bands = resolve_index(INDICES[name], band_nm, p.bands)
        if not bands.available:
            out.qc.append(_index_unavailable(bands))
            continue
        indices[name] = (bands, index_values(bands, stack), index_values(bands, organ_stack))
    temperature, thermal = _temperature(ctx, labels.shape)
    if temperature is not None and "sunny_leaves" in masks:
        out.traits.extend(_cwsi_traits(ctx, temperature, masks["sunny_leaves"], meta, p))
    for organ, m in masks.items():
        if organ != "image" and np.count_nonzero(m) < p.min_organ_pixels:
            continue
        if temperature is not None and organ != "image":
            out.traits.append(
                TraitValue(
                    organ,
                    "temperature",
                    organ_median(temperature, m),
                    "°C",
                    f"median_registered_{thermal}_over_organ_mask",
                )
            )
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
        for name, (bands, image_values, organ_values) in indices.items():
            values, tag = (image_values, "") if organ == "image" else (organ_values, fused_tag)
            out.traits.append(
                TraitValue(organ, name, organ_median(values, m), "1", f"{bands.method}{tag}")
            )
    return out


STEP = Step(
    name="traits",
    func=traits_step,
    sensors=(("master",),),
    needs=("brf", "organs"),
    uses=("register",),
    section="traits",
    context=("weather",),
    version="4",
    traits=("per-organ brf_<nm>", "vegetation indices", "temperature", "cwsi"),
    description="BRF, vegetation indices (ndvi, ndre, cirededge) and temperature per organ "
    "(on the registration's fused products)",
)
