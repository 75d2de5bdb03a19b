"""BRF inversion, irradiance sources and the per-date panel correction on synthetic data."""

from __future__ import annotations

import datetime as dt

import cv2
import numpy as np
import pytest

from phenofuse.calibrate.response import ResponseCurve
from phenofuse.config import CameraConfig, PanelConfig
from phenofuse.io.spectra import Spectrum
from phenofuse.radiometry import (
    BandSpec,
    RadiometryParams,
    RadiometryUnavailable,
    brf_band,
    compute_brf,
    ils_band_irradiance,
    observe_panel,
    panel_correction,
    panel_measured_brf,
    qc_messages,
    reflectance,
    select_irradiance,
)

TZ = dt.timezone(dt.timedelta(hours=2))
BANDS_NM = (490.0, 550.0, 680.0, 720.0, 800.0, 900.0)
MAX_DN = 1023.0


def make_bands(model: str = "linear") -> list[BandSpec]:
    out = []
    for i, nm in enumerate(BANDS_NM):
        c1 = 50000.0 + 5000.0 * i
        # Polynomial: 20 % below the linear curve at the top of the used range.
        coefs = (c1,) if model == "linear" else (c1, -16.0 * c1)
        out.append(
            BandSpec(
                name=f"ms{int(nm)}",
                band_nm=nm,
                bandwidth_nm=20.0 if nm == 900 else 10.0,
                curve=ResponseCurve(model, coefs),
                max_dn=MAX_DN,
            )
        )
    return out


def ils(scale: float = 1.0) -> Spectrum:
    wl = np.arange(350.0, 1001.0, 0.5)
    # A smooth daylight-like shape, W m-2 nm-1.
    return Spectrum(wl, scale * (1.2 * np.exp(-(((wl - 560.0) / 300.0) ** 2)) + 0.1))


def truth_brf(shape=(64, 80), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.array([0.04, 0.08, 0.05, 0.25, 0.45, 0.47], np.float32)
    return (base * rng.uniform(0.4, 1.4, (*shape, 1))).astype(np.float32)


def render_dn(brf, bands, spectrum, exposures, noise=None, rng=None):
    e = ils_band_irradiance(spectrum, bands).e_band_w_m2
    dn = {}
    for i, b in enumerate(bands):
        h = brf[..., i].astype(np.float64) * e[b.name] * exposures[b.name] / np.pi
        d = b.curve.dn(h)
        if noise is not None:
            d = np.round(d + rng.normal(0.0, 1.0, d.shape) * (1.0 + noise * d))
        dn[b.name] = d
    return dn


def exposures_for(bands, brf_max=None, spectrum=None, dn_max=750.0) -> dict[str, float]:
    """Per-band exposure putting the brightest pixel near ``dn_max`` on the linear curve
    (the relative exposures of the thesis' camera array)."""
    brf_max = truth_brf().reshape(-1, len(bands)).max(axis=0) if brf_max is None else brf_max
    e = ils_band_irradiance(spectrum or ils(), bands).e_band_w_m2
    return {
        b.name: dn_max
        * np.pi
        / (
            b.curve.coefficients[0]
            * float(np.atleast_1d(brf_max)[i % np.size(brf_max)])
            * e[b.name]
        )
        for i, b in enumerate(bands)
    }


@pytest.mark.parametrize("model", ["linear", "polynomial"])
def test_brf_exact_on_noiseless_data(model):
    bands = make_bands(model)
    # 160 x 160 px: large enough for the interpolated-table path of the polynomial inverse.
    truth = truth_brf(shape=(160, 160))
    exp = exposures_for(bands)
    dn = render_dn(truth, bands, ils(), exp)
    irr = ils_band_irradiance(ils(), bands)
    brf, used = compute_brf(dn, exp, bands[::-1], irr)  # any input order
    assert [b.band_nm for b in used] == list(BANDS_NM)
    assert brf.dtype == np.float32 and brf.shape == (*truth.shape[:2], 6)
    # float32 output: exact to a few ulp.
    np.testing.assert_allclose(brf, truth, rtol=2e-6)


def test_brf_within_two_percent_with_noise():
    bands = make_bands("polynomial")
    truth = truth_brf(seed=1)
    exp = exposures_for(bands)
    rng = np.random.default_rng(3)
    # Read noise 1 DN plus 0.5 % photon-like noise, then 10-bit rounding.
    dn = render_dn(truth, bands, ils(), exp, noise=0.005, rng=rng)
    brf, _ = compute_brf(dn, exp, bands, ils_band_irradiance(ils(), bands))
    rel = np.abs(brf / truth - 1.0)
    # Darkest pixels of a band sit at ~200 DN: 1 DN of read noise (0.5 %) + 0.5 % photon
    # noise + rounding keeps the 95th percentile per pixel under 2 %; the mean is unbiased.
    assert np.percentile(rel, 95) < 0.02
    assert abs(np.mean(brf / truth) - 1.0) < 0.002


def test_integer_lookup_equals_float_inverse():
    """uint16 images go through a per-DN lookup table; it agrees with the float path."""
    curve = make_bands("polynomial")[4].curve
    dn = np.random.default_rng(5).integers(0, 700, (200, 200)).astype(np.uint16)
    lut = curve.hlens(dn, dtype=np.float64)
    ref = curve.hlens(dn.astype(np.float64)[:100, :100], dtype=np.float64)  # exact path
    np.testing.assert_allclose(lut[:100, :100], ref, rtol=1e-12)
    np.testing.assert_allclose(curve.dn(lut), dn, rtol=1e-9, atol=1e-9)


def test_saturated_pixels_are_nan():
    b = make_bands()[4]
    dn = np.array([[100.0, 1023.0]])
    out = brf_band(dn, b.curve, 0.002, 20.0, max_dn=MAX_DN)
    assert np.isfinite(out[0, 0]) and np.isnan(out[0, 1])


def ms800_camera(**fields) -> CameraConfig:
    """An 800-nm camera of rig.toml with a linear response curve."""
    base = dict(kind="mono", width=1280, height=1024, bit_depth=10, fx=1818.0, band_nm=800)
    return CameraConfig(**{**base, "response_coefficients": [52000.0], **fields})


def test_band_spec_from_rig_camera():
    cam = ms800_camera()
    b = BandSpec.from_camera("ms800", cam)
    assert b.max_dn == 1023 and b.curve.coefficients == (52000.0,)
    with pytest.raises(RadiometryUnavailable) as err:
        BandSpec.from_camera("ms800", cam.model_copy(update={"response_coefficients": None}))
    assert err.value.reason == "no_response_curve:ms800"


def test_band_spec_uses_the_rig_filter_curve(tmp_path):
    # ILS E(λ) = 0.002 λ W m-2 nm-1. Measured filter: a triangle 780 -> 800 -> 830 nm peaking
    # at 80 % (normalised to a peak of 1). By hand: ∫ E T dλ = 0.002 · area · centroid with
    # area = 50 / 2 = 25 nm and centroid (780 + 800 + 830) / 3 = 803.333 nm: 40.1667 W m-2,
    # where the ideal 10-nm band 795-805 nm gives 0.002 · 800 · 10 = 16.0 W m-2.
    (tmp_path / "filters").mkdir()
    (tmp_path / "filters" / "ms800.csv").write_text(
        "wavelength_nm,transmittance\n770,0\n780,0\n800,80\n830,0\n840,0\n"
    )
    cam = ms800_camera(bandwidth_nm=10, filter_curve="filters/ms800.csv")
    wl = np.arange(350.0, 1001.0, 0.5)
    spectrum = Spectrum(wl, 0.002 * wl)
    measured = BandSpec.from_camera("ms800", cam, base_dir=tmp_path)
    ideal = BandSpec.from_camera("ms800", cam.model_copy(update={"filter_curve": None}))
    assert measured.filter_curve is not None and ideal.filter_curve is None
    e_measured = ils_band_irradiance(spectrum, [measured]).e_band_w_m2["ms800"]
    e_ideal = ils_band_irradiance(spectrum, [ideal]).e_band_w_m2["ms800"]
    assert e_measured == pytest.approx(0.002 * 25.0 * (780 + 800 + 830) / 3, rel=1e-5)
    assert e_ideal == pytest.approx(16.0, rel=1e-9)

    missing = tmp_path / "elsewhere" / "filters" / "ms800.csv"
    with pytest.raises(RadiometryUnavailable) as err:
        BandSpec.from_camera("ms800", cam, base_dir=tmp_path / "elsewhere")
    assert err.value.reason == "filter_curve_unreadable:ms800"
    assert str(missing) in str(err.value)
    (tmp_path / "filters" / "bad.csv").write_text("wavelength_nm,transmittance\n800,high\n")
    with pytest.raises(RadiometryUnavailable) as err:
        BandSpec.from_camera(
            "ms800", cam.model_copy(update={"filter_curve": "filters/bad.csv"}), base_dir=tmp_path
        )
    assert err.value.reason == "filter_curve_unreadable:ms800" and "bad.csv" in str(err.value)


# --------------------------------------------------------------------------------------
# Panel captures (ArUco marker + dark-grey target) and the per-date correction
# --------------------------------------------------------------------------------------

RHO_DARK_GREY = 0.21


def make_panel() -> PanelConfig:
    targets = {
        name: {
            "center_mm": [60.0 + 45.0 * i, 0.0],
            "size_mm": [36.0, 36.0],
            "wavelength_nm": [400.0, 1000.0],
            "reflectance": [rho, rho],
        }
        for i, (name, rho) in enumerate(
            [("black", 0.04), ("dark_grey", RHO_DARK_GREY), ("light_grey", 0.42)]
        )
    }
    return PanelConfig(marker_id=3, marker_size_mm=40.0, targets=targets)


def panel_reflectance_image(panel: PanelConfig, shape=(300, 480)) -> np.ndarray:
    """Fronto-parallel panel, 2 px/mm, marker centre at (70, 150) px, rendered at 4x and
    area-averaged."""
    k, s = 4, 2.0
    h, w = shape
    img = np.full((h * k, w * k), 0.15, np.float32)
    ox, oy = 70.0 * k, 150.0 * k

    def rect(cx, cy, sx, sy, value):
        x0, x1 = int(ox + (cx - sx / 2) * s * k), int(ox + (cx + sx / 2) * s * k)
        y0, y1 = int(oy + (cy - sy / 2) * s * k), int(oy + (cy + sy / 2) * s * k)
        img[y0:y1, x0:x1] = value
        return x0, y0, x1 - x0

    rect(90.0, 0.0, 240.0, 70.0, 0.9)  # white board around everything
    x0, y0, side = rect(0.0, 0.0, panel.marker_size_mm, panel.marker_size_mm, 0.9)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, panel.aruco_dictionary))
    marker = cv2.aruco.generateImageMarker(dictionary, panel.marker_id, side)
    img[y0 : y0 + side, x0 : x0 + side] = np.where(marker > 127, 0.9, 0.04)
    for t in panel.targets.values():
        rect(*t.center_mm, *t.size_mm, t.reflectance[0])
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def panel_capture(panel, bands, light: float, ils_gain: float, seed: int):
    """DN images of a panel capture under ``light`` while the ILS reads ``ils_gain`` x the
    true irradiance (the date-dependent offset of the thesis, Fig. 39)."""
    rho = panel_reflectance_image(panel)
    rho = np.repeat(rho[..., None], len(bands), axis=2)
    exp = exposures_for(bands, 0.9, ils(light), dn_max=800.0)  # white board at ~800 DN
    dn = render_dn(rho, bands, ils(light), exp, noise=0.003, rng=np.random.default_rng(seed))
    return dn, exp, ils(light * ils_gain)


def observed(panel, bands, light, ils_gain, seed, hour):
    dn, exp, record = panel_capture(panel, bands, light, ils_gain, seed)
    t = dt.datetime(2021, 6, 10, hour, 0, tzinfo=TZ)
    obs = observe_panel(dn, exp, bands, panel, f"panel_{hour}", t)
    return obs, record


def test_panel_observation_samples_reference_target():
    panel = make_panel()
    bands = make_bands()
    obs, record = observed(panel, bands, 1.0, 1.0, 0, 9)
    assert set(obs.target_dn) == {b.name for b in bands}
    measured = panel_measured_brf(obs, bands, ils_band_irradiance(record, bands))
    # Exact ILS: the measured dark-grey BRF is its theoretical value (noise 0.3 %, median
    # over ~900 px).
    for name, value in measured.items():
        assert value == pytest.approx(RHO_DARK_GREY, rel=0.003), name


@pytest.mark.parametrize(
    ("start_gain", "end_gain", "expected_used"),
    [
        (1.05, 1.06, "mean"),  # start and end within 3 %: their mean
        (1.04, 1.15, "start"),  # differ by > 3 %: keep the one closer to theory (start)
        (1.16, 0.97, "end"),  # ... here the end
    ],
)
def test_per_date_panel_correction(start_gain, end_gain, expected_used):
    """A biased ILS (as on some thesis dates) makes every BRF of the date off by
    1 / gain; the dark-grey correction of the chosen panel capture removes it."""
    panel = make_panel()
    bands = make_bands()
    theory = {b.name: RHO_DARK_GREY for b in bands}
    start, rec_s = observed(panel, bands, 1.0, start_gain, 1, 9)
    end, rec_e = observed(panel, bands, 0.8, end_gain, 2, 17)
    m_start = panel_measured_brf(start, bands, ils_band_irradiance(rec_s, bands))
    m_end = panel_measured_brf(end, bands, ils_band_irradiance(rec_e, bands))
    corr = panel_correction(m_start, m_end, theory, tolerance=0.03)
    assert set(corr.used.values()) == {expected_used}
    assert ("panel_start_end_differ" in corr.qc) == (expected_used != "mean")

    # A canopy capture at noon whose ILS carries the bias of the chosen capture.
    gain = {"start": start_gain, "end": end_gain, "mean": None}[expected_used]
    truth = truth_brf(seed=4)
    exp = exposures_for(bands)
    dn = render_dn(truth, bands, ils(0.9), exp)
    noon = dt.datetime(2021, 6, 10, 13, 0, tzinfo=TZ)
    if gain is None:
        # Mean of both: exact when the canopy ILS gain is the harmonic mean of the two.
        gain = 2.0 / (1.0 / start_gain + 1.0 / end_gain)
    result = reflectance(dn, exp, bands, noon, ils(0.9 * gain), correction=corr)
    assert result.source == "ils"
    assert set(result.correction) == {b.name for b in bands}
    # Panel noise 0.3 % -> corrected BRF within 0.5 % of the truth.
    np.testing.assert_allclose(result.brf, truth, rtol=0.005)
    uncorrected = reflectance(
        dn, exp, bands, noon, ils(0.9 * gain), params=RadiometryParams(panel_correction=False)
    )
    assert np.median(np.abs(uncorrected.brf / truth - 1)) > 0.02


def test_panel_correction_single_capture_and_missing_bands():
    corr = panel_correction({"ms800": 0.2}, None, {"ms800": 0.21, "ms490": 0.21})
    assert corr.factors == {"ms800": pytest.approx(1.05)}
    assert corr.used == {"ms800": "start"} and corr.qc == "panel_one_capture"
    assert corr.as_dict()["theoretical"]["ms490"] == 0.21


def test_missing_ils_uses_nearest_panel_of_the_date():
    panel = make_panel()
    bands = make_bands()
    morning, _ = observed(panel, bands, 1.0, 1.0, 5, 9)
    evening, _ = observed(panel, bands, 0.6, 1.0, 6, 18)
    other_day = morning.__class__(
        "panel_other_day",
        morning.time + dt.timedelta(days=1, hours=1),
        morning.target_dn,
        morning.exposure_s,
        morning.reflectance,
    )
    truth = truth_brf(seed=7)
    exp = exposures_for(bands)
    t = dt.datetime(2021, 6, 10, 10, 30, tzinfo=TZ)
    dn = render_dn(truth, bands, ils(1.0), exp)  # same light as the morning panel
    result = reflectance(dn, exp, bands, t, None, panels=[evening, other_day, morning])
    assert result.source == "panel"
    assert result.qc == ("ils_missing:panel_irradiance:panel_9",)
    assert result.correction == {}  # already referenced to the panel's theory
    np.testing.assert_allclose(result.brf, truth, rtol=0.005)


def test_no_ils_no_panel_raises_typed_reason():
    bands = make_bands()
    t = dt.datetime(2021, 6, 10, 10, 30, tzinfo=TZ)
    with pytest.raises(RadiometryUnavailable) as err:
        select_irradiance(t, bands, None, [])
    assert err.value.reason == "no_ils_no_panel"
    # A panel of another date does not count.
    panel = make_panel()
    obs, _ = observed(panel, bands, 1.0, 1.0, 8, 9)
    late = dt.datetime(2021, 6, 12, 10, 0, tzinfo=TZ)
    with pytest.raises(RadiometryUnavailable) as err:
        select_irradiance(late, bands, None, [obs], timezone="Europe/Brussels")
    assert err.value.reason == "no_ils_no_panel"


def test_qc_messages_split_joined_flags_and_name_the_bands():
    pairs = qc_messages(
        ("panel_start_end_differ:ms490,ms550;panel_one_capture", "ils_missing:panel_irradiance:p9")
    )
    codes = [c for c, _ in pairs]
    assert codes == [
        "panel_start_end_differ:ms490,ms550",
        "panel_one_capture",
        "ils_missing:panel_irradiance:p9",
    ]
    messages = dict(pairs)
    assert "ms490,ms550" in messages[codes[0]] and "panel_tolerance" in messages[codes[0]]
    assert "capture p9" in messages[codes[2]]
    assert all(m != c for c, m in pairs)
