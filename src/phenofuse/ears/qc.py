"""The ear stage's qc flags as records a person can act on (see :mod:`phenofuse.qc`)."""

from __future__ import annotations

from phenofuse.ears.tiling import MISSCALE_FIX, misscale_message
from phenofuse.qc import Qc


def qc_record(flag: str, default_distance_m: float) -> Qc:
    """The :class:`Qc` of one flag of :attr:`EarResult.qc` (``code`` or ``code:value``).

    ``default_distance_m`` is ``[ears] default_ear_distance_m`` (for the message).
    """
    code, _, value = flag.partition(":")
    if code == "ear_masks_rejected":
        ears = "1 detected ear" if value == "1" else f"{value} detected ears"
        return Qc(
            code,
            f"{ears} got no ear-like mask in their box (the Fig. 20 rejection rule, [ears] "
            "min_fill ... max_centroid_offset): counted, but left out of the ear mask and "
            "ear_ratio",
        )
    if code == "ear_distance_default":
        why = {"no_stereo": "no stereo depth", "few_ear_depths": "too few ears with a depth"}
        return Qc(
            code,
            f"{why.get(value, value)}: ear_density uses the footprint at [ears] "
            f"default_ear_distance_m = {default_distance_m:g} m",
        )
    if code == "ear_bit_depth_guessed":
        return Qc(
            code,
            f"the RGB camera's bit depth is not in rig.toml: {value} bits assumed from the "
            "image's maximum for the 8-bit conversion",
            fix="set bit_depth of the RGB camera in rig.toml",
        )
    if code == "ear_tiling_misscaled":
        requested, _, rest = value.partition(":")
        scale, _, basis = rest.partition(":")
        try:
            message = misscale_message(requested, float(scale), basis)
        except ValueError:
            message = f"[ears] tiling = '{requested}' rescales ears far from the training scale"
        return Qc(code, message, fix=MISSCALE_FIX)
    return Qc(code, flag)
