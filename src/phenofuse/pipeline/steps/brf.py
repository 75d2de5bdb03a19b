"""``brf``: reflectance (BRF) maps of every band in the master frame; sun and sky."""

from __future__ import annotations

from zoneinfo import ZoneInfo

import numpy as np

from phenofuse.io.images import InputError
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue
from phenofuse.pipeline.steps._common import band_specs, crop, frame_crop
from phenofuse.qc import Qc
from phenofuse.radiometry import (
    PanelCorrection,
    RadiometryParams,
    RadiometryUnavailable,
    reflectance,
    sky_conditions,
)
from phenofuse.radiometry import qc_messages as brf_qc_messages
from phenofuse.radiometry.panels import observation


def _band_dn(ctx: StepContext, bands, out: StepOutput) -> dict[str, np.ndarray]:
    """Digital numbers of every band in the (cropped) master frame."""
    master = ctx.rig.master
    box = frame_crop(ctx)
    dn: dict[str, np.ndarray] = {}
    for b in bands:
        if b.name == master:
            dn[b.name] = crop(ctx.image(b.name), box)
        elif ctx.has_product(f"aligned_{b.name}"):
            dn[b.name] = ctx.product(f"aligned_{b.name}")
        else:
            out.qc.append(
                Qc(
                    f"not_registered:{b.name}",
                    f"{b.name} is not registered to the master: left out of the BRF",
                )
            )
    if master not in dn:
        raise InputError(
            f"no_response_curve:{master}",
            f"{master} has no response curve: no BRF",
            fix="run 'phenofuse calibrate response' or set response_coefficients in rig.toml",
        )
    return dn


def _sky_traits(ctx: StepContext, sky, p: RadiometryParams, out: StepOutput) -> None:
    lo, hi = ctx.rig.ils.range_nm
    if sky.qc:
        out.qc.append(
            Qc(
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
                f"ct_eq16(E0={p.solar_constant_w_m2:g}W/m2,range={lo:g}-{hi:g}nm)",
            )
        )


def brf_step(ctx: StepContext) -> StepOutput:
    """BRF maps of every band in the master frame (docs/methods/radiometry.md): inverse
    response, ILS band irradiance (or the nearest panel capture), per-date panel correction;
    sun and sky."""
    p: RadiometryParams = ctx.params  # type: ignore[assignment]
    cap, rig = ctx.capture, ctx.rig
    bands, qc = band_specs(ctx)
    out = StepOutput(qc=qc)
    dn = _band_dn(ctx, bands, out)
    ils = None
    try:
        ils = cap.ils()
    except InputError as exc:
        out.qc.append(Qc(exc.reason, exc.message))
    panels = [observation(o) for o in ctx.context.get("panels", [])]
    date = cap.time.astimezone(ZoneInfo(ctx.timezone)).date().isoformat()
    corr_d = ctx.context.get("panel_corrections", {}).get(date) if p.panel_correction else None
    corr = PanelCorrection(**corr_d) if corr_d else None
    used = [b for b in bands if b.name in dn]
    exposures = {b.name: cap.exposure(b.name) for b in used}
    try:
        res = reflectance(dn, exposures, used, cap.time, ils, panels, corr, p, ctx.timezone)
    except RadiometryUnavailable as exc:
        raise InputError(exc.reason, str(exc)) from exc
    out.qc.extend(Qc(code, message) for code, message in brf_qc_messages(res.qc))
    out.rasters["brf"] = [res.brf[..., i] for i in range(res.brf.shape[2])]
    h, w = res.brf.shape[:2]
    box = frame_crop(ctx)
    x0, y0 = (box[0], box[1]) if box else (0, 0)
    out.frame = {
        "reference": rig.master,
        "crop": [x0, y0, x0 + w, y0 + h],
        "bands": list(res.bands),
        "band_nm": list(res.band_nm),
    }
    site = cap.site
    sky = sky_conditions(
        cap.time, site.latitude, site.longitude, site.elevation_m, ils, tuple(rig.ils.range_nm), p
    )
    _sky_traits(ctx, sky, p, out)
    method = f"brf_inverse_response(irradiance={res.source},panel_correction={corr is not None})"
    for i, nm in enumerate(res.band_nm):
        out.traits.append(
            TraitValue("image", f"brf_{nm:g}", float(np.nanmedian(res.brf[..., i])), "1", method)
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


STEP = Step(
    name="brf",
    func=brf_step,
    sensors=(("master",),),
    uses=("register",),
    section="radiometry",
    outputs=("brf",),
    context=("panels", "panel_corrections"),
    version="2",
    traits=("brf_<nm>", "sun_zenith", "cloudiness_index"),
    description="BRF per band (inverse response, ILS or panel irradiance, date correction),"
    " sun_zenith, cloudiness_index, brf_<nm>",
)
