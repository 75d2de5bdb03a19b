"""Digital numbers to reflectance (BRF): the camera model (black level, gain, vignetting),
the inverse response, the irradiance; sun position and sky conditions
(docs/methods/radiometry.md).

The response-curve model itself (:class:`~phenofuse.calibrate.response.ResponseCurve`) and
the band-integral convention (:mod:`phenofuse.io.spectra`) live in lower layers and are
re-exported here.
"""

from phenofuse.calibrate.response import ResponseCurve
from phenofuse.io.spectra import Spectrum, band_integral, band_mean
from phenofuse.params.radiometry import RadiometryParams
from phenofuse.radiometry.brf import (
    BandIrradiance,
    BandSpec,
    BrfResult,
    DnCorrection,
    PanelCorrection,
    PanelObservation,
    RadiometryUnavailable,
    apply_panel_correction,
    brf_band,
    camera_sensitivity,
    carry_sensitivity,
    compute_brf,
    flat_field_sensitivity,
    ils_band_irradiance,
    locate_panel_targets,
    observe_panel,
    panel_band_irradiance,
    panel_correction,
    panel_measured_brf,
    panel_target_reflectance,
    qc_messages,
    radial_sensitivity,
    reflectance,
    row_sensitivity,
    select_irradiance,
)
from phenofuse.radiometry.sun import SkyConditions, cloudiness_index, sky_conditions, sun_position

__all__ = [
    "BandIrradiance",
    "BandSpec",
    "BrfResult",
    "DnCorrection",
    "PanelCorrection",
    "PanelObservation",
    "RadiometryParams",
    "RadiometryUnavailable",
    "ResponseCurve",
    "SkyConditions",
    "Spectrum",
    "apply_panel_correction",
    "band_integral",
    "band_mean",
    "brf_band",
    "camera_sensitivity",
    "carry_sensitivity",
    "cloudiness_index",
    "compute_brf",
    "flat_field_sensitivity",
    "ils_band_irradiance",
    "locate_panel_targets",
    "observe_panel",
    "panel_band_irradiance",
    "panel_correction",
    "panel_measured_brf",
    "panel_target_reflectance",
    "qc_messages",
    "radial_sensitivity",
    "reflectance",
    "row_sensitivity",
    "select_irradiance",
    "sky_conditions",
    "sun_position",
]
