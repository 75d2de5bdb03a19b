"""``panel``: reference-target readings of panel captures (per-date BRF correction)."""

from __future__ import annotations

from zoneinfo import ZoneInfo

from phenofuse.io.images import InputError
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, StepSkipped, TraitValue
from phenofuse.pipeline.steps._common import band_specs
from phenofuse.pipeline.steps.brf import dn_corrections
from phenofuse.qc import Qc
from phenofuse.radiometry import (
    RadiometryUnavailable,
    ils_band_irradiance,
    observe_panel,
    panel_measured_brf,
)


def panel_step(ctx: StepContext) -> StepOutput:
    """Reference-target DN of a panel capture (docs/methods/radiometry.md), and the BRF it
    measures with its own ILS record: the inputs of the per-date correction and of the
    ILS-less captures."""
    panel = ctx.context.get("panel_config")
    if panel is None:
        raise StepSkipped(
            "no_panel_toml",
            "the campaign has no paths.panel: panel unused",
            fix="describe the panel in panel.toml and set [paths] panel",
        )
    bands, qc = band_specs(ctx)
    images = {b.name: ctx.image(b.name) for b in bands}
    cap = ctx.capture
    out = StepOutput(qc=qc)
    exposures = cap.exposures
    timed = [b for b in bands if b.name in exposures]
    corrections = dn_corrections(ctx, timed, exposures, out)
    bands = [b for b in bands if b.name not in exposures or b.name in corrections]
    obs = observe_panel(
        images, exposures, bands, panel, cap.capture_id, cap.time, corrections=corrections
    )
    if not obs.target_dn:
        what, fix = {
            "aruco": (
                f"the panel's ArUco marker {panel.marker_id} was found",
                "check marker_id and aruco_dictionary in panel.toml",
            ),
            "qr": (
                "the panel's QR code"
                + (f" matching {panel.qr_text!r}" if panel.qr_text else "")
                + " was decoded",
                "check qr_text in panel.toml, and that the code is sharp and in view",
            ),
            "region": (
                "a region_px of the reference target is given",
                "give [targets.NAME] region_px for the cameras of the capture",
            ),
        }[panel.kind]
        raise InputError(
            "panel_not_found",
            f"capture {cap.capture_id}: {what} in no band (or the reference target "
            f"{panel.reference_target!r} has no reflectance for the bands, or is saturated)",
            fix=fix,
        )
    missing = [b.name for b in bands if b.name not in obs.target_dn]
    if missing:
        out.qc.append(
            Qc(
                "panel_not_found:" + ",".join(missing),
                "panel or its reference target not usable in " + ", ".join(missing),
            )
        )
    measured: dict[str, float] = {}
    try:
        irr = ils_band_irradiance(cap.ils(), bands)
        measured = panel_measured_brf(obs, bands, irr)
    except (InputError, RadiometryUnavailable) as exc:
        out.qc.append(Qc(getattr(exc, "reason", "no_ils"), str(exc)))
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


STEP = Step(
    name="panel",
    func=panel_step,
    sensors=(("master",),),
    kinds=("panel",),
    context=("panel_config",),
    version="2",
    traits=("panel_brf_<nm>",),
    description="reference-target DN and BRF of panel captures (per-date correction)",
)
