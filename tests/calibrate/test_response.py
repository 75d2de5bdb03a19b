"""Response-curve calibration on synthetic panel images with a known response."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from phenofuse.calibrate.response import (
    PanelShot,
    ResponseCurve,
    ResponseFitParams,
    calibrate_camera,
    fit_response,
    locate_panel,
    response_figure,
    target_polygons,
    target_reflectance,
)
from phenofuse.config import PanelConfig
from phenofuse.io.spectra import Spectrum

MAX_DN = 1023.0  # 10-bit camera
BAND, WIDTH = 800.0, 10.0
PX_PER_MM_CANVAS = 6.0


def make_panel() -> PanelConfig:
    # Four 40 x 40 mm targets in a row right of a 50 mm marker; spectra slightly sloped so
    # the band mean differs from the value at the centre.
    wl = [400.0, 1000.0]
    targets = {}
    for i, (name, rho) in enumerate(
        [("black", 0.05), ("dark_grey", 0.2), ("light_grey", 0.45), ("white", 0.85)]
    ):
        targets[name] = {
            "center_mm": [65.0 + 50.0 * i, 0.0],
            "size_mm": [40.0, 40.0],
            "wavelength_nm": wl,
            "reflectance": [rho * 0.95, rho * 1.05],
        }
    return PanelConfig(marker_id=7, marker_size_mm=50.0, targets=targets)


def panel_reflectance_canvas(panel: PanelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Band reflectance of the panel plane (x -45..245 mm, y -45..45 mm) and the map
    mm -> canvas px."""
    s = PX_PER_MM_CANVAS
    x0, y0, x1, y1 = -45.0, -45.0, 245.0, 45.0
    canvas = np.full((int((y1 - y0) * s), int((x1 - x0) * s)), 0.9, np.float32)  # white board
    # Canvas pixel i covers [i, i + 1) mm * s; OpenCV puts pixel centres at integers.
    mm_to_canvas = np.array([[s, 0, -x0 * s - 0.5], [0, s, -y0 * s - 0.5], [0, 0, 1]], float)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, panel.aruco_dictionary))
    side = int(panel.marker_size_mm * s)
    marker = cv2.aruco.generateImageMarker(dictionary, panel.marker_id, side)
    r0 = int(-y0 * s - side / 2)
    c0 = int(-x0 * s - side / 2)
    canvas[r0 : r0 + side, c0 : c0 + side] = np.where(marker > 127, 0.9, 0.04)
    rho = target_reflectance(panel, BAND, WIDTH)
    for name, t in panel.targets.items():
        cx, cy = t.center_mm
        w, h = t.size_mm
        a = mm_to_canvas @ [cx - w / 2, cy - h / 2, 1]
        b = mm_to_canvas @ [cx + w / 2, cy + h / 2, 1]
        canvas[int(a[1]) : int(b[1]), int(a[0]) : int(b[0])] = rho[name]
    return canvas, mm_to_canvas


@functools.lru_cache(maxsize=4)
def render_shots(curve: ResponseCurve, n_shots: int = 40, seed: int = 0):
    """Panel images at log-spaced exposure times under varying light, with noise (cached:
    several tests reuse the same series)."""
    rng = np.random.default_rng(seed)
    panel = make_panel()
    canvas, mm_to_canvas = panel_reflectance_canvas(panel)
    width, height = 800, 600
    # mm -> image px: rotation, scale 2.2 px/mm, mild perspective.
    angle = np.deg2rad(8.0)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) * 2.2
    mm_to_img = np.array(
        [[rot[0, 0], rot[0, 1], 170.0], [rot[1, 0], rot[1, 1], 300.0], [2e-4, 1e-4, 1.0]]
    )
    # Render at 4x and average 4 x 4 blocks: pixels integrate the scene like a sensor.
    k = 4
    up = np.array([[k, 0, (k - 1) / 2], [0, k, (k - 1) / 2], [0, 0, 1]], float)
    warp = up @ mm_to_img @ np.linalg.inv(mm_to_canvas)
    fine = cv2.warpPerspective(
        canvas, warp, (width * k, height * k), flags=cv2.INTER_LINEAR, borderValue=0.15
    )
    rho_img = cv2.resize(fine, (width, height), interpolation=cv2.INTER_AREA)
    wl = np.arange(350.0, 1001.0, 1.0)
    shots = []
    for t in np.geomspace(0.002, 0.08, n_shots):
        light = rng.uniform(0.6, 1.3)
        spectrum = Spectrum(wl, light * (1.0 + 0.0004 * (wl - 350.0)))
        e_band = float(np.trapezoid(spectrum.values[445:456], wl[445:456]))
        h = rho_img.astype(np.float64) * e_band * t / np.pi
        dn = curve.dn(h) + rng.normal(0.0, 1.5, h.shape)
        shots.append(PanelShot(np.clip(np.round(dn), 0, MAX_DN).astype(np.uint16), t, spectrum))
    return panel, shots, mm_to_img


@pytest.mark.parametrize(
    ("model", "coefficients"),
    [("linear", (9000.0,)), ("polynomial", (10000.0, -12000.0))],
)
def test_calibration_recovers_known_coefficients(model, coefficients):
    truth = ResponseCurve(model, coefficients)
    panel, shots, _ = render_shots(truth)
    fit = calibrate_camera(shots, panel, BAND, WIDTH, MAX_DN, ResponseFitParams(model=model))
    # 1 % on every coefficient (the brief's bar); median of ~1000 px per target makes the
    # per-sample noise ~0.05 DN, so the fit is much better than that in practice.
    assert fit.curve.coefficients == pytest.approx(coefficients, rel=0.01)
    assert fit.r2 > 0.999
    # Long exposures saturate the white target: those samples must have been dropped.
    assert fit.n_dropped > 0
    assert fit.dn.max() < 0.98 * MAX_DN
    assert fit.n_samples > 60


def test_saturated_samples_would_bias_the_fit():
    """Keeping saturated samples (max share 1) visibly breaks the linear fit: the rule that
    drops them is what makes the test above pass."""
    truth = ResponseCurve("linear", (9000.0,))
    panel, shots, _ = render_shots(truth)
    loose = ResponseFitParams(model="linear", max_saturated_share=1.0)
    fit = calibrate_camera(shots, panel, BAND, WIDTH, MAX_DN, loose)
    assert abs(fit.curve.coefficients[0] / 9000.0 - 1.0) > 0.01


def test_locate_panel_maps_targets():
    truth = ResponseCurve("linear", (9000.0,))
    panel, shots, mm_to_img = render_shots(truth, n_shots=12)
    location = locate_panel(shots[8].image, panel)
    assert location is not None
    polys = target_polygons(location, panel)
    for name, t in panel.targets.items():
        centre = cv2.perspectiveTransform(np.array([[t.center_mm]], float), mm_to_img).reshape(2)
        # Sub-pixel marker corners (~0.2 px error) extrapolated up to 4 marker sides away
        # give ~0.6 px here: 1.5 px is far inside the 60 % sampled core of an 88-px target.
        assert polys[name].mean(axis=0) == pytest.approx(centre, abs=1.5)
    assert locate_panel(np.full((200, 300), 500, np.uint16), panel) is None


def test_fit_through_origin_and_inverse():
    rng = np.random.default_rng(1)
    h = rng.uniform(0.0, 0.08, 200)
    cubic = ResponseCurve("polynomial", (10000.0, -12000.0, 5000.0))  # increasing everywhere
    fit = fit_response(h, cubic.dn(h), "polynomial", 3)
    assert fit.curve.coefficients == pytest.approx(cubic.coefficients, rel=1e-8)
    assert fit.r2 == pytest.approx(1.0)
    assert cubic.hlens_max() == np.inf
    # Vectorised monotone inversion is exact on the increasing branch...
    for truth in (cubic, ResponseCurve("polynomial", (10000.0, -12000.0))):
        assert truth.hlens(truth.dn(h), dtype=np.float64) == pytest.approx(h, rel=1e-9, abs=1e-12)
    # ... and NaN above the top of the curve (quadratic peaks at H = 10000 / 24000).
    top = truth.hlens_max()
    assert top == pytest.approx(10000.0 / 24000.0)
    assert np.isfinite(top)
    assert np.isnan(truth.hlens(np.array([truth.dn(top) + 1.0]))[0])


def test_response_figure():
    rng = np.random.default_rng(2)
    fits = {}
    for name, c in [("ms490", 8000.0), ("ms800", 12000.0)]:
        h = rng.uniform(0, 0.05, 50)
        fits[name] = fit_response(h, c * h + rng.normal(0, 2, h.size))
    fig = response_figure(fits)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 2
    assert "R²" in visible[0].get_title()


def test_target_order_check():
    """A mis-located panel that swaps or mixes targets is caught by the DN order."""
    from phenofuse.calibrate.response import TargetSample, targets_in_order

    rho = {"black": 0.05, "dark_grey": 0.2, "light_grey": 0.45, "white": 0.85}

    def sample(dn, saturated=0.0):
        return TargetSample(dn, dn, 100, saturated, dn)

    good = {"black": sample(30), "dark_grey": sample(110), "light_grey": sample(260)}
    good["white"] = sample(1023, saturated=1.0)  # saturated: left out of the check
    assert targets_in_order(good, rho)
    swapped = {**good, "dark_grey": sample(300)}
    assert not targets_in_order(swapped, rho)
    assert sample(12.0).value("median") == 12.0
