"""The stereo stage's qc flags as records a person can act on.

:func:`~phenofuse.stereo.measure.stereo_capture` reports what went wrong as short flags
(``code`` or ``code:value``); :func:`qc_record` turns one into a :class:`~phenofuse.qc.Qc`
that says what happened and which setting to change.
"""

from __future__ import annotations

from phenofuse.qc import Qc

_RANGES = {
    "disparity_range_widened": (
        "the disparity histogram piled up at the range's limit (objects nearer than the "
        "range covered)",
        "raise [stereo] num_disparities if this is frequent",
    ),
    "disparity_range_clamped": (
        "the matching grid is narrower than the range",
        "lower [stereo] binning",
    ),
}
#: The traits the leaf-angle flags concern (the heights of the same step stand).
LEAF_ANGLE_TRAITS = ("leaf_angle_mean",)

_PLAIN = {
    "leaf_angle_unavailable": "too few leaf pixels with depth for the leaf-plane fits",
    "no_plant_mask": "no plant mask: every pixel counts as plant",
    "too_few_plant_heights": "too few plant pixels with a height for the height traits",
}


def qc_record(flag: str, min_agreement: float, ground_m: float) -> Qc:
    """The :class:`Qc` of one stereo flag.

    Parameters
    ----------
    flag
        ``code`` or ``code:value`` as in :attr:`StereoResult.qc`.
    min_agreement
        ``[stereo] leaf_angle_min_agreement`` (for the message).
    ground_m
        Ground distance used (m).
    """
    code, _, value = flag.partition(":")
    if code == "ground_distance" and value == "nominal":  # the platform's height: heights hold
        return Qc(
            code,
            "no soil usable for the ground estimate: ground = [stereo] "
            f"ground_fallback_distance_m ({ground_m:.3f} m)",
            severity="info",
        )
    if code == "ground_distance":
        return Qc(
            code,
            f"no soil usable for the ground estimate: ground = {value} of all depths "
            f"({ground_m:.3f} m), unreliable in a closed canopy",
            fix="set [stereo] ground_fallback_distance_m to the platform's nominal height",
        )
    if code == "soil_colour_ambiguous":
        return Qc(
            code,
            f"ripening canopy: {float(value):.0%} of the left image is soil-coloured (bare "
            "soil, ripe straw and pale ears look alike) while yellow tissue shows; those "
            "pixels count as soil in the plant mask but are not used for the ground estimate",
            severity="info",
        )
    if code == "leaf_angle_noise_dominated" and value == "nan":
        return Qc(
            code,
            "too few neighbouring leaf-plane fits to tell leaf shape from stereo noise: "
            "leaf_angle_mean may be noise",
            traits=LEAF_ANGLE_TRAITS,
        )
    if code == "leaf_angle_noise_dominated":
        return Qc(
            code,
            f"neighbouring leaf-plane fits agree at {value} (< [stereo] "
            f"leaf_angle_min_agreement = {min_agreement:g}): leaf_angle_mean is dominated by "
            "stereo noise",
            traits=LEAF_ANGLE_TRAITS,
        )
    if code == "leaf_angle_unavailable":
        return Qc(code, _PLAIN[code], traits=LEAF_ANGLE_TRAITS)
    if code in _RANGES:
        before, _, after = value.partition("->")
        what, fix = _RANGES[code]
        return Qc(code, f"disparity range {before} -> {after} px: {what}", fix=fix)
    if code in _PLAIN:
        return Qc(code, _PLAIN[code])
    return Qc(flag.split("->")[0] if "->" in flag else flag, flag)
