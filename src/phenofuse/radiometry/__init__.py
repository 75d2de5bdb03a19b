"""Digital numbers to reflectance (BRF), sun position and sky conditions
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
    PanelCorrection,
    PanelObservation,
    RadiometryUnavailable,
    apply_panel_correction,
    brf_band,
    compute_brf,
    ils_band_irradiance,
    observe_panel,
    panel_band_irradiance,
    panel_correction,
    panel_measured_brf,
    qc_messages,
    reflectance,
    select_irradiance,
)
from phenofuse.radiometry.sun import SkyConditions, cloudiness_index, sky_conditions, sun_position

__all__ = [
    "BandIrradiance",
    "BandSpec",
    "BrfResult",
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
    "cloudiness_index",
    "compute_brf",
    "ils_band_irradiance",
    "observe_panel",
    "panel_band_irradiance",
    "panel_correction",
    "panel_measured_brf",
    "qc_messages",
    "reflectance",
    "select_irradiance",
    "sky_conditions",
    "sun_position",
]
